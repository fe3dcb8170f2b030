"""The policy server's replies that the end-to-end deploy tests do not reach (issue 33):
``superseded``, the request refusals of ``_parse``, session expiry, the protocol check,
and serving on after the model failed. Real gRPC over loopback, ``ClockPolicy`` served."""

from __future__ import annotations

import time

import grpc
import numpy as np
import pytest

from remac_ft.deploy import policy_pb2 as pb
from remac_ft.deploy.server import PolicyServer, ServedPolicy
from remac_ft.deploy.wire import DTYPES, PROTOCOL, encode
from test_deploy import LAYOUT, P, D, client, served, server, spec  # noqa: F401 (server: the fixture)


def _req(sid, tick=5, **kw):
    base = dict(session_id=sid, tick=tick, state=encode(np.array([float(tick)])), horizon=8)
    base.update(kw)
    return pb.ChunkRequest(**base)


def _chunk(reply):
    return np.frombuffer(reply.chunk.data, dtype=DTYPES["float32"]).reshape(P, D)


def _refused(call, *args, **kw):
    with pytest.raises(grpc.RpcError) as ex:
        call(*args, timeout=5, **kw)
    return ex.value.code(), ex.value.details()


def test_an_older_request_is_superseded_without_computing(server):
    srv, pol = server()
    c = client(srv)
    sid = c.connect().session_id
    reply = c.stub.Predict(_req(sid, tick=10), timeout=5)
    assert not reply.superseded and _chunk(reply)[0, 0] == 1000
    n = len(pol.calls)
    old = c.stub.Predict(_req(sid, tick=7, prefix=encode(np.zeros((P, D))), prefix_len=8, delay=2), timeout=5)
    assert old.superseded and old.tick == 7 and not old.chunk.data
    assert old.delay == 2 and old.prefix_len == 8
    assert len(pol.calls) == n  # the model never saw it
    # another robot's older tick is its own business
    c2 = client(srv)
    sid2 = c2.connect().session_id
    assert not c2.stub.Predict(_req(sid2, tick=3), timeout=5).superseded
    c.close()
    c2.close()


def test_parse_refuses_inconsistent_prefix_fields(server):
    srv, pol = server()
    c = client(srv)
    sid = c.connect().session_id
    prefix = encode(np.zeros((P, D)))
    cases = {
        "delay: 3 without a prefix": _req(sid, delay=3),
        f"prefix_len: {P + 1}, must be in [0, P={P}]": _req(sid, prefix=prefix, prefix_len=P + 1, delay=1),
        f"horizon: {P + 1}, must be in [1, P={P}]": _req(sid, horizon=P + 1),
    }
    for msg, r in cases.items():
        code, details = _refused(c.stub.Predict, r)
        assert code == grpc.StatusCode.INVALID_ARGUMENT and msg in details, (msg, details)
    assert srv.servicer.errors == len(cases) and pol.calls == []
    ok = c.stub.Predict(_req(sid, prefix=prefix, prefix_len=P, delay=P - 8), timeout=5)
    assert not ok.superseded and ok.delay == P - 8 and ok.prefix_len == P
    c.close()


def test_a_camera_policy_refuses_missing_or_misshaped_images():
    sp, pol = served()
    cam = ServedPolicy(sp.strategy, LAYOUT, 0.02, sp.fingerprint, ("top",), (4, 6))
    srv = PolicyServer(cam, "127.0.0.1", 0, log=lambda m: None)
    try:
        robot = spec()
        robot.cameras.append("top")
        robot.image_size.extend([4, 6])
        c = client(srv, spec=robot)
        sid = c.connect().session_id
        code, details = _refused(c.stub.Predict, _req(sid))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "images: missing" in details
        bad = _req(sid)
        bad.images.CopyFrom(encode(np.zeros((1, 6, 4, 3), np.uint8), "uint8"))
        code, details = _refused(c.stub.Predict, bad)
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "images: shape (1, 6, 4, 3)" in details
        assert pol.calls == []
        c.close()
    finally:
        srv.stop(None)


def _short_lived_server(idle_s: float):
    """max_sessions=1 and sessions that expire after ``idle_s`` (the knob is ``session_idle_s``
    where the server takes one, else the servicer's ``ttl``)."""
    import inspect

    sp, _ = served()
    kw = {"session_idle_s": idle_s} if "session_idle_s" in inspect.signature(PolicyServer).parameters else {}
    srv = PolicyServer(sp, "127.0.0.1", 0, max_sessions=1, log=lambda m: None, **kw)
    if not kw:
        srv.servicer.ttl = idle_s
    return srv


def test_idle_sessions_expire_and_free_their_place():
    srv = _short_lived_server(0.3)
    try:
        a = client(srv)
        sid_a = a.connect().session_id
        b = client(srv)
        with pytest.raises(Exception, match="server busy"):
            b.connect()
        a.channel.close()  # a vanishes without Bye (and without keepalives)
        time.sleep(0.6)  # past its idle time: the next handshake expires it
        sid_b = b.connect().session_id
        code, details = _refused(b.stub.Predict, _req(sid_a))  # a's old session, asked for by anyone
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "unknown session" in details
        assert not b.stub.Predict(_req(sid_b), timeout=5).superseded
        b.close()
    finally:
        srv.stop(None)


def test_another_protocol_version_is_refused(server):
    srv, _ = server()
    c = client(srv)
    hello = pb.HelloRequest(protocol=PROTOCOL + 1, robot=spec(), seed=0, client="old robot")
    code, details = _refused(c.stub.Handshake, hello)
    assert code == grpc.StatusCode.FAILED_PRECONDITION
    assert f"protocol {PROTOCOL + 1} is not supported (server speaks {PROTOCOL})" in details
    assert c.connect().session_id  # the same robot with this protocol is accepted
    c.close()


def test_the_server_serves_on_after_an_inference_error(server):
    srv, pol = server()
    c = client(srv)
    sid = c.connect().session_id
    pol.fail = True
    code, details = _refused(c.stub.Predict, _req(sid, tick=4))
    assert code == grpc.StatusCode.INTERNAL and "ClockPolicy asked to fail" in details
    assert srv.servicer.errors == 1
    pol.fail = False
    reply = c.stub.Predict(_req(sid, tick=6), timeout=5)
    np.testing.assert_allclose(_chunk(reply)[:, 0], 600 + np.arange(P))
    c.close()


def test_bye_closes_the_session_and_tolerates_an_unknown_one(server):
    srv, _ = server(token="s3cret")
    said = []
    srv.servicer.log = said.append
    c = client(srv, token="s3cret")
    sid = c.connect().session_id
    c.stub.Predict(_req(sid), timeout=5, metadata=c.metadata)
    c.stub.Bye(pb.ByeRequest(session_id=sid), timeout=5, metadata=c.metadata)
    assert any(m.startswith(f"session {sid[:8]} closed after 1 chunks") for m in said)
    code, details = _refused(c.stub.Predict, _req(sid, tick=9), metadata=c.metadata)
    assert code == grpc.StatusCode.FAILED_PRECONDITION and "unknown session" in details  # closed
    c.stub.Bye(pb.ByeRequest(session_id="never-opened"), timeout=5, metadata=c.metadata)  # no error
    code, _ = _refused(c.stub.Bye, pb.ByeRequest(session_id=sid))  # no token
    assert code == grpc.StatusCode.UNAUTHENTICATED
    c.channel.close()
