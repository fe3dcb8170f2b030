"""The gate in front of every ``remac-ft serve`` handler: the token first, then the body.

Why an interceptor: checked inside each handler, the token came *after* gRPC had received
and deserialized the body, so an unauthenticated peer could have 16 MiB parsed per call,
got INTERNAL ("Exception deserializing request!") for garbage, and wrote a traceback into
the server log each time. ``RequestGate`` runs on the call's metadata alone, before any
byte of the body is read:

* with a token, a call must carry exactly one ``x-remac-token`` entry equal to it
  (constant-time comparison; two entries are refused, whatever they hold). A refused call
  is answered UNAUTHENTICATED by a handler that never reads the request stream, so the
  body is not parsed and no handler of ours runs. gRPC Python has no per-call receive
  limit (only the server's ``max_message_bytes``), so gRPC's core may still take in the
  bytes a client pushes; nothing here looks at them. Refusals are counted and logged at
  the 1st, 10th, 100th, ...
* an accepted call's body is parsed here, not by gRPC: a body that is not the method's
  message is INVALID_ARGUMENT naming it, with no traceback in the log.
"""

from __future__ import annotations

import hmac

import grpc
from google.protobuf.message import DecodeError

TOKEN_KEY = "x-remac-token"


def _refuse(details: str):
    def behavior(request_iterator, context):  # never iterates: the body is not read
        context.abort(grpc.StatusCode.UNAUTHENTICATED, details)

    return grpc.stream_unary_rpc_method_handler(behavior)


def _parse_inside(handler: grpc.RpcMethodHandler, method: str) -> grpc.RpcMethodHandler:
    """``handler`` with its request deserialized in the handler's thread, a failure being
    INVALID_ARGUMENT (unary-unary handlers; others are returned unchanged)."""
    parse = handler.request_deserializer
    if handler.request_streaming or handler.response_streaming or parse is None:
        return handler
    inner = handler.unary_unary
    name = method.rsplit("/", 1)[-1]

    def behavior(body: bytes, context):
        try:
            request = parse(body)
        except (DecodeError, ValueError, TypeError) as ex:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT,
                          f"the body of {name} is not a valid message ({type(ex).__name__}): "
                          "send a message of policy.proto, e.g. a ChunkRequest to Predict")
        return inner(request, context)

    return grpc.unary_unary_rpc_method_handler(behavior, response_serializer=handler.response_serializer)


class RequestGate(grpc.ServerInterceptor):
    def __init__(self, token: str | None = None, log=None):
        self.token = token or None
        self.log = log or (lambda msg: None)
        self.refused = 0

    def _allowed(self, metadata) -> str | None:
        """None when the call may pass, else why not."""
        if self.token is None:
            return None
        got = [v for k, v in (metadata or ()) if k == TOKEN_KEY]
        if len(got) > 1:
            return f"{len(got)} {TOKEN_KEY} entries: send the token exactly once"
        value = got[0] if got else ""
        if isinstance(value, bytes):
            value = value.decode("latin-1")
        if not hmac.compare_digest(value.encode("utf-8", "surrogateescape"), self.token.encode()):
            return "wrong or missing token: start the robot with the server's token (token= or $REMAC_FT_TOKEN)"
        return None

    def intercept_service(self, continuation, handler_call_details):
        why = self._allowed(handler_call_details.invocation_metadata)
        if why is not None:
            self.refused += 1
            n = self.refused
            if str(n).rstrip("0") == "1":  # the 1st, 10th, 100th, ...: never a flood of lines
                self.log(f"refused an unauthenticated call ({why.split(':')[0]}); {n} so far")
            return _refuse(why)
        handler = continuation(handler_call_details)
        if handler is None:  # unknown method: gRPC answers UNIMPLEMENTED
            return None
        return _parse_inside(handler, handler_call_details.method)
