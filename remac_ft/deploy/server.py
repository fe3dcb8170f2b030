"""The policy server of ``remac-ft serve``: gRPC, one model call at a time, no pickle.

Why a server: on a real robot the policy often runs on another machine (SPEC section 10).
The server answers chunk requests with the *same* strategy objects the evaluation harness
uses (``execution.strategies``), so naive, RTC and REMAC behave as they were measured.

* Handshake: the robot sends its ``RobotSpec``; a robot whose action size, state layout,
  control period, chunk size, cameras or pinned fingerprint differ is refused with
  FAILED_PRECONDITION naming every mismatch. Accepted robots get a session (their own
  sampling-noise generator), up to ``max_sessions`` at once (more are refused with
  RESOURCE_EXHAUSTED; idle sessions expire after ``session_ttl_s``).
* Predict: the request is validated (``wire.decode``: dtype, shape, byte count, finite
  values; 0 <= delay <= P - horizon) before the model sees it; a bad one gets
  INVALID_ARGUMENT and the server goes on serving. Requests are served one at a time per
  model (a lock); a request whose session already sent a newer observation is answered
  ``superseded`` without computing -- the server predicts from the most recent
  observation it has, as often as the robot asks. Every reply carries the compute time
  and the prefix length and delay the policy was given.
* ``token``: every call must carry it (metadata ``x-remac-token``); a wrong or missing one
  is UNAUTHENTICATED. Comparison is constant-time.
* Messages over ``max_message_bytes`` are refused by gRPC itself (RESOURCE_EXHAUSTED).

Transport is plain HTTP/2 without TLS: bind loopback (the default) or a trusted network.
"""

from __future__ import annotations

import hmac
import sys
import threading
import time
import uuid
from concurrent import futures
from dataclasses import dataclass, field

import grpc
import numpy as np
import torch

from remac_ft.deploy import policy_pb2 as pb
from remac_ft.deploy import policy_pb2_grpc as pb_grpc
from remac_ft.deploy.wire import (
    DEFAULT_MAX_MESSAGE_BYTES, PROTOCOL, WireError, decode, encode, spec_mismatches,
)
from remac_ft.execution.strategies import Strategy

TOKEN_KEY = "x-remac-token"
LOOPBACK = ("127.0.0.1", "localhost", "::1")


@dataclass
class ServedPolicy:
    """A strategy plus what the handshake tells the robot about it."""

    strategy: Strategy
    state_layout: str
    control_period_s: float
    fingerprint: str
    cameras: tuple = ()
    image_size: tuple = ()
    q_max: int = 0

    def hello(self, session_id: str, max_bytes: int) -> pb.HelloReply:
        pol = self.strategy.runner.policy
        p = self.strategy.chunk_size
        return pb.HelloReply(
            session_id=session_id, fingerprint=self.fingerprint, method=self.strategy.name,
            policy_type=pol.policy_type or type(pol).__name__, action_dim=pol.action_dim,
            state_dim=pol.shape_meta.state_dim, chunk_size=p, state_layout=self.state_layout,
            control_period_s=self.control_period_s, max_message_bytes=max_bytes, max_delay=p - 1,
            q_max=int(self.q_max or 0), protocol=PROTOCOL)


@dataclass
class Session:
    generator: torch.Generator
    latest_tick: int = -1
    last_seen: float = field(default_factory=time.monotonic)
    served: int = 0


class PolicyServicer(pb_grpc.PolicyServiceServicer):
    def __init__(self, served: ServedPolicy, *, token: str | None = None, max_sessions: int = 4,
                 session_ttl_s: float = 60.0, max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
                 log=None):
        self.served = served
        self.token = token or None
        self.max_sessions = int(max_sessions)
        self.ttl = float(session_ttl_s)
        self.max_bytes = int(max_message_bytes)
        self.sessions: dict[str, Session] = {}
        self.model_lock = threading.Lock()
        self.sessions_lock = threading.Lock()
        self.log = log or (lambda msg: print(f"[remac-ft serve] {msg}", file=sys.stderr, flush=True))
        self.errors = 0
        self.requests = 0
        # what the policy was last given, per session (the tests compare it with what was sent)
        self.received: dict[str, list[dict]] = {}
        self.record = False

    # --------------------------------------------------------------------------------- helpers
    def _auth(self, context) -> None:
        if self.token is None:
            return
        got = dict(context.invocation_metadata()).get(TOKEN_KEY, "")
        if not hmac.compare_digest(str(got).encode(), self.token.encode()):
            context.abort(grpc.StatusCode.UNAUTHENTICATED,
                          "wrong or missing token: start the robot with the server's token=")

    def _expire(self) -> None:
        now = time.monotonic()
        for sid in [s for s, v in self.sessions.items() if now - v.last_seen > self.ttl]:
            del self.sessions[sid]
            self.log(f"session {sid[:8]} expired (idle > {self.ttl:g} s)")

    # --------------------------------------------------------------------------------- RPCs
    def Handshake(self, request: pb.HelloRequest, context) -> pb.HelloReply:
        self._auth(context)
        if request.protocol != PROTOCOL:
            context.abort(grpc.StatusCode.FAILED_PRECONDITION,
                          f"protocol {request.protocol} is not supported (server speaks {PROTOCOL}); "
                          "use the same remac-ft version on both sides")
        reply = self.served.hello("", self.max_bytes)
        bad = spec_mismatches(reply, request.robot, self.served.cameras, self.served.image_size)
        if bad:
            self.log(f"refused {request.client or context.peer()}: " + "; ".join(bad))
            context.abort(grpc.StatusCode.FAILED_PRECONDITION,
                          "the robot does not match the served policy: " + "; ".join(bad))
        with self.sessions_lock:
            self._expire()
            if len(self.sessions) >= self.max_sessions:
                context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED,
                              f"server busy: {len(self.sessions)} robots connected (max_sessions="
                              f"{self.max_sessions}); stop one or start the server with a larger max_sessions=")
            sid = uuid.uuid4().hex
            gen = torch.Generator(device=self.served.strategy.runner.device).manual_seed(int(request.seed))
            self.sessions[sid] = Session(gen)
        self.log(f"session {sid[:8]} opened by {request.client or context.peer()} "
                 f"(method {self.served.strategy.name}, seed {request.seed})")
        reply.session_id = sid
        return reply

    def Bye(self, request: pb.ByeRequest, context) -> pb.ByeReply:
        self._auth(context)
        with self.sessions_lock:
            s = self.sessions.pop(request.session_id, None)
        if s is not None:
            self.log(f"session {request.session_id[:8]} closed after {s.served} chunks")
        return pb.ByeReply()

    def _parse(self, request: pb.ChunkRequest) -> tuple[dict, np.ndarray | None, int, int]:
        strat = self.served.strategy
        pol = strat.runner.policy
        p, d_act = strat.chunk_size, pol.action_dim
        obs = {"state": decode(request.state, "state", shape=(pol.shape_meta.state_dim,))}
        if self.served.cameras:
            if not request.HasField("images"):
                raise WireError("images: missing (the policy takes camera images)")
            h, w = self.served.image_size
            obs["images"] = decode(request.images, "images", dtype="uint8",
                                   shape=(len(self.served.cameras), h, w, 3))
        horizon = int(request.horizon)
        if not 1 <= horizon <= p:
            raise WireError(f"horizon: {horizon}, must be in [1, P={p}]")
        prefix = None
        if request.HasField("prefix"):
            prefix = decode(request.prefix, "prefix", shape=(p, d_act))
            if not 0 <= request.prefix_len <= p:
                raise WireError(f"prefix_len: {request.prefix_len}, must be in [0, P={p}]")
            if not 0 <= request.delay <= p - horizon:
                raise WireError(f"delay: {request.delay}, must be in [0, P - horizon = {p - horizon}]")
        elif request.delay != 0:
            raise WireError(f"delay: {request.delay} without a prefix (a query without prefix has delay 0)")
        return obs, prefix, int(request.delay), horizon

    def Predict(self, request: pb.ChunkRequest, context) -> pb.ChunkReply:
        self._auth(context)
        self.requests += 1
        with self.sessions_lock:
            session = self.sessions.get(request.session_id)
            if session is None:
                context.abort(grpc.StatusCode.FAILED_PRECONDITION,
                              "unknown session (the server restarted or the session expired): handshake again")
            session.last_seen = time.monotonic()
            session.latest_tick = max(session.latest_tick, int(request.tick))
        try:
            obs, prefix, delay, horizon = self._parse(request)
        except WireError as ex:
            self.errors += 1
            self.log(f"bad request from {context.peer()}: {ex}")
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, f"malformed request: {ex}")
        strat = self.served.strategy
        with self.model_lock:
            if session.latest_tick > request.tick:  # a newer observation of this robot is waiting
                return pb.ChunkReply(tick=request.tick, superseded=True, delay=delay,
                                     prefix_len=request.prefix_len)
            t0 = time.perf_counter()
            try:
                strat.generator = session.generator
                batch = {k: v[None] for k, v in obs.items()}
                chunk = strat.propose(batch, None if prefix is None else prefix[None],
                                      np.array([delay]), horizon)[0]
            except Exception as ex:  # the model failed on this input: report it, keep serving
                self.errors += 1
                self.log(f"inference failed: {ex!r}")
                context.abort(grpc.StatusCode.INTERNAL, f"inference failed: {ex!r}")
            compute = time.perf_counter() - t0
            session.served += 1
            if self.record:
                self.received.setdefault(request.session_id, []).append(
                    {"tick": int(request.tick), "delay": delay, "horizon": horizon,
                     "prefix_len": int(request.prefix_len), "state": obs["state"].copy(),
                     "prefix": None if prefix is None else prefix.copy()})
        return pb.ChunkReply(tick=request.tick, chunk=encode(chunk), compute_s=compute, delay=delay,
                             prefix_len=request.prefix_len)


class PolicyServer:
    """A started gRPC server around a ``ServedPolicy``; ``port=0`` picks a free port."""

    def __init__(self, served: ServedPolicy, host: str = "127.0.0.1", port: int = 50051, *,
                 token: str | None = None, max_sessions: int = 4, workers: int = 8,
                 max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES, log=None):
        self.servicer = PolicyServicer(served, token=token, max_sessions=max_sessions,
                                       max_message_bytes=max_message_bytes, log=log)
        opts = [("grpc.max_receive_message_length", int(max_message_bytes)),
                ("grpc.max_send_message_length", int(max_message_bytes)),
                ("grpc.so_reuseport", 0)]
        self.server = grpc.server(futures.ThreadPoolExecutor(max_workers=int(workers)), options=opts)
        pb_grpc.add_PolicyServiceServicer_to_server(self.servicer, self.server)
        self.host = host
        self.port = self.server.add_insecure_port(f"{_bracket(host)}:{int(port)}")
        if self.port == 0:
            raise OSError(f"could not bind {host}:{port} (in use? pick another port=)")
        self.server.start()

    @property
    def address(self) -> str:
        return f"{_bracket(self.host)}:{self.port}"

    def stop(self, grace: float | None = 1.0) -> None:
        self.server.stop(grace).wait()

    def wait(self) -> None:
        self.server.wait_for_termination()


def _bracket(host: str) -> str:
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def load_served(ckpt: str, method: str = "remac", *, device: str = "cpu", num_steps: int | None = None,
                rtc_beta: float | None = None) -> ServedPolicy:
    """Load ``ckpt`` (anything ``remac_ft.runs.load_run`` accepts) and build ``method``'s strategy
    with the run's sampling settings, as ``remac-ft eval`` does."""
    from remac_ft.checkpoint import weights_fingerprint
    from remac_ft.deploy.wire import served_layout
    from remac_ft.execution.strategies import make_strategy
    from remac_ft.policies.runner import PolicyRunner
    from remac_ft.runs import load_run

    run = load_run(ckpt)
    base = PolicyRunner(*run.base, device=device) if run.base is not None else None
    remac = PolicyRunner(*run.remac, device=device) if run.remac is not None else None
    tt = getattr(run, "ttrtc", None)  # a training-time RTC finetune, where the run has one
    ttrtc = PolicyRunner(*tt, device=device) if tt is not None else None
    recipe = run.recipe or {}
    sampling = dict(recipe.get("sampling") or {})
    sampling.update({k: v for k, v in (run.sampling or {}).items() if v is not None})
    kw = {"num_steps": num_steps if num_steps is not None else sampling.get("num_steps"),
          "init": sampling.get("init", "prefix"),
          "rtc_beta": float(rtc_beta if rtc_beta is not None else (recipe.get("eval") or {}).get("rtc_beta", 5.0))}
    strategy = make_strategy(method, base, remac, ttrtc=ttrtc, **kw)
    if strategy.schedule != "async" or strategy.ensemble:
        raise ValueError(f"method {method!r} cannot be served: the robot client executes the latest chunk "
                         "asynchronously (serve naive, rtc, remac, remac+rtc, bid, ...)")
    sm = strategy.runner.policy.shape_meta
    layout, period = served_layout(run)  # task.name=dataset: the dataset's features and fps
    return ServedPolicy(strategy, layout, period,
                        weights_fingerprint(strategy.runner.policy.state_dict()),
                        tuple(sm.cameras), tuple(sm.image_size) if sm.cameras else (),
                        {id(remac): run.q_max, id(ttrtc): getattr(run, "ttrtc_q_max", None)}.get(
                            id(strategy.runner)) or 0)
