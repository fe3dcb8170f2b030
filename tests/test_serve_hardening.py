"""`remac-ft serve` against hostile and broken clients (issue 30), over loopback.

One test per finding of the outside tester: an extreme observation and a policy that
returns NaN never put a non-finite chunk on the wire; a refused request cannot poison a
session's ticks; robots that vanish without Bye free their slots within seconds while a
live robot's keepalive holds its own; undefined handshake fields and tensors the policy
does not take are refused; a client name cannot forge a log line; the token is checked
before the body is parsed. Then the robot client: the new refusals are outages (hold the
last action, retry), not the end of the episode. Servers run in-process on 127.0.0.1;
every wait is bounded.
"""

import logging
import time

import grpc
import numpy as np
import pytest
import torch

from remac_ft.checkpoint import weights_fingerprint
from remac_ft.deploy import policy_pb2 as pb
from remac_ft.deploy.client import Refused, RobotClient
from remac_ft.deploy.server import PolicyServer, ServedPolicy
from remac_ft.deploy.wire import DTYPES, WireError, decode, encode
from remac_ft.execution.strategies import make_strategy
from remac_ft.execution.toy import ClockPolicy, TickRobot, identity_stats
from remac_ft.policies.runner import PolicyRunner

P, D = 16, 2
LAYOUT = "toy:clock(1)"
HUGE = 3e38  # finite float32, passes a NaN/Inf check


class NanClock(ClockPolicy):
    """ClockPolicy that answers observations whose tick is in ``bad`` with NaN and Inf (a
    model blowing up on an input it was never trained on)."""

    def __init__(self, bad=(), **kw):
        super().__init__(P, state_dim=1, action_dim=D, **kw)
        self.bad = set(bad)

    def predict_chunk(self, obs, prefix=None, delay=0, **kw):
        out = super().predict_chunk(obs, prefix, delay, **kw)
        for i, t in enumerate(obs["state"][:, 0].tolist()):
            if int(t) in self.bad:
                out[i, ::2] = float("nan")
                out[i, 1::2] = float("inf")
        return out


def clock_served(bad=()):
    """The clock (identity statistics: raw = normalized) with the output bound at 10^4
    standard deviations: its actions are 100 t + j, inside it for the ticks < 99 used here."""
    pol = NanClock(bad)
    runner = PolicyRunner(pol, identity_stats(1, D))
    return ServedPolicy(make_strategy("remac", runner, runner), LAYOUT, 0.02, weights_fingerprint(pol.state_dict()),
                        max_action_z=1e4)


def flow_served():
    """A tiny untrained flow policy with the ALOHA transfer cube's shapes (the tester's case)."""
    from remac_ft.policies.base import ShapeMeta
    from remac_ft.policies.registry import build_policy

    torch.manual_seed(0)
    pol = build_policy("flow", {"chunk_size": 8, "dim": 16, "num_heads": 2, "num_layers": 1, "num_steps": 2},
                       ShapeMeta(35, 14))
    runner = PolicyRunner(pol, identity_stats(35, 14))
    return ServedPolicy(make_strategy("remac", runner, runner), "transfer_cube:qpos(14)+qvel(14)+env_state(7)",
                        0.02, weights_fingerprint(pol.state_dict()))


@pytest.fixture
def serve():
    started = []

    def start(sp=None, **kw):
        lines = []
        s = PolicyServer(sp or clock_served(), "127.0.0.1", 0, log=lines.append, **kw)
        s.lines = lines
        started.append(s)
        return s

    yield start
    for s in started:
        s.stop(None)


def spec(**over):
    s = pb.RobotSpec(action_dim=D, state_dim=1, state_layout=LAYOUT, control_period_s=0.02)
    for k, v in over.items():
        if isinstance(v, list):
            getattr(s, k).extend(v)
        else:
            setattr(s, k, v)
    return s


def client(srv, **kw):
    kw.setdefault("connect_timeout_s", 10.0)
    return RobotClient(srv.address, kw.pop("spec", spec()), **kw)


def chunk_of(reply, p=P, d=D):
    return np.frombuffer(reply.chunk.data, dtype=DTYPES["float32"]).reshape(p, d)


def req(sid, tick, state=None, **kw):
    return pb.ChunkRequest(session_id=sid, tick=tick, state=encode(np.array([float(tick)]) if state is None else state),
                           horizon=kw.pop("horizon", 8), **kw)


def refused(call, *args, **kw) -> grpc.RpcError:
    with pytest.raises(grpc.RpcError) as ex:
        call(*args, timeout=5, **kw)
    return ex.value


# ------------------------------------------------------------------- 1. never a non-finite chunk

def test_extreme_observation_is_refused_not_answered_with_nan(serve):
    srv = serve(flow_served())
    robot = pb.RobotSpec(action_dim=14, state_dim=35, state_layout=srv.servicer.served.state_layout,
                         control_period_s=0.02)
    c = RobotClient(srv.address, robot, connect_timeout_s=10)
    sid = c.connect().session_id
    ok = pb.ChunkRequest(session_id=sid, tick=1, state=encode(np.zeros(35)), horizon=4)
    big_state = pb.ChunkRequest(session_id=sid, tick=2, state=encode(np.full(35, HUGE)), horizon=4)
    big_prefix = pb.ChunkRequest(session_id=sid, tick=3, state=encode(np.zeros(35)), horizon=4,
                                 prefix=encode(np.full((8, 14), HUGE)), prefix_len=4, delay=2)
    for r, field in ((big_state, "state"), (big_prefix, "prefix")):
        err = refused(c.stub.Predict, r)
        assert err.code() == grpc.StatusCode.INVALID_ARGUMENT, err.details()
        assert field in err.details() and "standard deviations" in err.details()
    reply = c.stub.Predict(ok, timeout=5)  # still serving, and a normal chunk is finite
    assert np.isfinite(chunk_of(reply, 8, 14)).all()
    c.close()


def test_a_non_finite_chunk_is_never_sent_and_is_logged_once_per_session(serve):
    srv = serve(clock_served(bad={7, 9}))
    c = client(srv)
    sid = c.connect().session_id
    for tick in (7, 9):
        err = refused(c.stub.Predict, req(sid, tick))
        assert err.code() == grpc.StatusCode.INTERNAL, err.details()
        assert "not sent" in err.details() and "NaN or infinite" in err.details()
        assert dict(err.trailing_metadata()).get("x-remac-fault") == "chunk"
    assert srv.servicer.refused_chunks == 2
    assert sum("refused a chunk" in line for line in srv.lines) == 1  # once per session, then counted
    np.testing.assert_allclose(chunk_of(c.stub.Predict(req(sid, 10), timeout=5))[:, 0], 1000 + np.arange(P))
    # finite but far outside the training range (here > 10^4 standard deviations): refused as well
    err = refused(c.stub.Predict, req(sid, 2000))
    assert err.code() == grpc.StatusCode.INTERNAL and "standard deviations" in err.details()
    c.close()
    assert any("closed after 1 chunks (3 refused)" in line for line in srv.lines), srv.lines


# ------------------------------------------------------------------- 2. a refused request changes nothing

def test_a_refused_request_cannot_poison_the_session(serve):
    srv = serve()
    c = client(srv)
    sid = c.connect().session_id
    top = 2 ** 63 - 1
    err = refused(c.stub.Predict, req(sid, top, state=np.array([5.0]), horizon=0))  # invalid: horizon 0
    assert err.code() == grpc.StatusCode.INVALID_ARGUMENT
    reply = c.stub.Predict(req(sid, 5), timeout=5)
    assert not reply.superseded and chunk_of(reply)[0, 0] == 500  # answered, not "superseded"
    # a well-formed request with an absurd tick is refused too (ticks advance by a bounded step)
    for bad in (top, 5 + srv.servicer.sessions.max_tick_step + 1, -1):
        err = refused(c.stub.Predict, req(sid, bad, state=np.array([6.0])))
        assert err.code() == grpc.StatusCode.INVALID_ARGUMENT and "tick" in err.details(), err.details()
    reply = c.stub.Predict(req(sid, 6), timeout=5)
    assert not reply.superseded and chunk_of(reply)[0, 0] == 600
    assert c.stub.Predict(req(sid, 4), timeout=5).superseded  # older than the newest: skipped, as before
    c.close()


# ------------------------------------------------------------------- 3. vanished robots free their slots

def test_robots_that_vanish_without_bye_free_their_slots_within_seconds(serve):
    srv = serve()  # the defaults: 4 sessions, idle sessions closed after a few seconds
    live = client(srv)
    sid = live.connect().session_id  # a live robot that sends no query for a while: its keepalive holds the slot
    accepted = 0
    for _ in range(20):  # crash, kill -9, network loss: the channel goes, no Bye
        c = client(srv)
        try:
            c.connect(timeout_s=2)
            accepted += 1
        except Refused as ex:
            assert "server busy" in str(ex)
        c.channel.close()
    assert accepted == 3
    t0, new = time.monotonic(), client(srv)
    while True:
        try:
            new.connect(timeout_s=2)
            break
        except Refused:
            assert time.monotonic() - t0 < 12, "a new robot was locked out"
            time.sleep(0.2)
    waited = time.monotonic() - t0
    assert waited < 12
    idle = srv.servicer.sessions.idle_s
    time.sleep(max(0.0, idle + 0.5 - waited))  # the live robot has sent no query for longer than the timeout
    reply = live.stub.Predict(req(sid, 3), timeout=5, metadata=live.metadata)
    assert chunk_of(reply)[0, 0] == 300  # never evicted
    assert new.hello.session_idle_s == idle
    live.close()
    new.close()


# ------------------------------------------------------------------- 4. undefined handshake fields, foreign tensors

@pytest.mark.parametrize("over, field", [
    ({"control_period_s": float("nan")}, "control_period_s"),
    ({"control_period_s": float("inf")}, "control_period_s"),
    ({"control_period_s": 0.0}, "control_period_s"),
    ({"control_period_s": -0.02}, "control_period_s"),
    ({"state_layout": ""}, "state_layout"),
    ({"action_dim": 0}, "action_dim"),
    ({"chunk_size": -1}, "chunk_size"),
    ({"image_size": [120, 160]}, "image_size"),
    ({"fingerprint": "not hex!"}, "fingerprint"),
    ({"horizon": P + 1}, "horizon"),
])
def test_handshake_refuses_undefined_spec_fields(serve, over, field):
    srv = serve()
    with pytest.raises(Refused, match=field):
        client(srv, spec=spec(**over)).connect()
    assert not srv.servicer.sessions.sessions


def test_tensors_the_policy_does_not_take_are_refused(serve):
    srv = serve()
    c = client(srv)
    sid = c.connect().session_id
    # a state policy sent images, even a declared (1, 2^32, 2^32, 3) with no bytes
    absurd = pb.Tensor(dtype="uint8", shape=[1, 2 ** 32, 2 ** 32, 3], data=b"")
    for images in (absurd, encode(np.zeros((1, 4, 4, 3)), "uint8")):
        err = refused(c.stub.Predict, req(sid, 5, images=images))
        assert err.code() == grpc.StatusCode.INVALID_ARGUMENT and "images" in err.details(), err.details()
    with pytest.raises(WireError, match="bytes"):  # 2^64 elements must not wrap around to 0
        decode(absurd, "images", dtype="uint8")
    err = refused(c.stub.Predict, req(sid, 5, prefix_len=3))  # a prefix length without a prefix
    assert err.code() == grpc.StatusCode.INVALID_ARGUMENT and "prefix_len" in err.details()
    c.close()


def test_advertised_max_delay_is_what_predict_accepts(serve):
    srv = serve()
    c = client(srv)
    hello = c.connect()
    assert hello.max_delay == P - 1  # no declared horizon: horizon 1
    prefix = encode(np.zeros((P, D)))
    assert c.stub.Predict(req(hello.session_id, 1, horizon=1, prefix=prefix, prefix_len=P - 1,
                              delay=hello.max_delay), timeout=5).chunk.data
    c.close()
    c = client(srv, spec=spec(horizon=8))
    hello = c.connect()
    assert hello.max_delay == P - 8
    sid = hello.session_id
    assert c.stub.Predict(req(sid, 1, prefix=prefix, prefix_len=8, delay=hello.max_delay), timeout=5).chunk.data
    for kw in ({"delay": hello.max_delay + 1}, {"horizon": 7, "delay": 1}):
        err = refused(c.stub.Predict, req(sid, 2, prefix=prefix, prefix_len=8, **{"horizon": 8, **kw}))
        assert err.code() == grpc.StatusCode.INVALID_ARGUMENT
    c.close()


# ------------------------------------------------------------------- 5. log injection

def test_a_client_name_cannot_forge_log_lines(serve):
    srv = serve()
    forged = "robot\n[remac-ft serve] session deadbeef closed after 0 chunks\r\n" + "x" * 100_000
    c = client(srv, client_name=forged)
    c.connect()
    c.close()
    opened = [line for line in srv.lines if "opened by" in line]
    assert len(opened) == 1
    assert all("\n" not in line and "\r" not in line for line in srv.lines)
    assert "robot\\n[remac-ft serve]" in opened[0] and len(opened[0]) < 500
    assert not any(line.startswith("[remac-ft serve] session deadbeef") for line in srv.lines)


# ------------------------------------------------------------------- 6. authentication before parsing

def test_token_is_checked_before_the_body_is_parsed(serve, caplog):
    srv = serve(token="s3cret")
    ch = grpc.insecure_channel(srv.address, options=[("grpc.max_send_message_length", 32 * 1024 * 1024)])
    raw = ch.unary_unary("/remac_ft.deploy.v1.PolicyService/Predict")
    with caplog.at_level(logging.DEBUG, logger="grpc"):
        for body, meta in ((b"\xff\xff\xff\xff garbage", ()),
                           (b"\xff" * (15 * 1024 * 1024), ()),  # never received and parsed
                           (b"", (("x-remac-token", "s3cret"), ("x-remac-token", "s3cret"))),
                           (b"", (("x-remac-token", "guess"), ("x-remac-token", "s3cret")))):
            err = refused(raw, body, metadata=meta)
            assert err.code() == grpc.StatusCode.UNAUTHENTICATED, (err.code(), err.details())
        # with the token, a body that is not a ChunkRequest is a clear INVALID_ARGUMENT, not INTERNAL
        err = refused(raw, b"\xff\xff\xff\xff garbage", metadata=(("x-remac-token", "s3cret"),))
        assert err.code() == grpc.StatusCode.INVALID_ARGUMENT and "ChunkRequest" in err.details()
    assert not [r for r in caplog.records if r.name.startswith("grpc")], [r.getMessage() for r in caplog.records]
    assert srv.servicer.requests == 0  # no handler ran for the unauthenticated calls
    ch.close()


# ------------------------------------------------------------------- the robot client: refusals are outages

class GlitchRobot(TickRobot):
    """A TickRobot whose sensors read 3e38 for a few ticks."""

    def __init__(self, bad):
        super().__init__()
        self.bad = set(bad)

    def get_observation(self):
        obs = super().get_observation()
        if len(self.sent) in self.bad:
            obs["state"][:] = HUGE
        return obs


@pytest.mark.parametrize("case", ["nan_chunk", "glitched_sensor"])
def test_robot_holds_through_refusals_and_resumes(serve, case):
    bad = set(range(20, 40))
    srv = serve(clock_served(bad=bad if case == "nan_chunk" else ()))
    robot = GlitchRobot(bad if case == "glitched_sensor" else ())
    c = client(srv, horizon=4, backoff=(0.02, 0.1))
    try:
        log = c.run(robot, 90, seed=0)  # no Refused: the episode goes on
    finally:
        c.close()
    assert len(robot.sent) == 90 and all(np.isfinite(a).all() for a in robot.sent)
    assert log.errors and len(log.faults) >= 1 and log.faults[0]["end_tick"] is not None
    assert log.starved > 0  # the last chunk ran out and its last action was held ...
    f = log.faults[0]
    held = np.array(robot.sent[f["end_tick"] - f["ticks_held"]: f["end_tick"]])
    assert len(held) and (held == held[0]).all()
    assert max(q["tick"] for q in log.queries) >= 40  # ... and chunks flowed again afterwards
    assert not any(q["tick"] in bad for q in log.queries)  # nothing computed from a refused query was used


# ------------------------------------------------------------------- the command line

@pytest.mark.parametrize("arg, msg", [("session_idle_s=nan", "session_idle_s"), ("session_idle_s=0", "session_idle_s"),
                                      ("max_input_z=-1", "max_input_z"), ("max_action_z=inf", "max_action_z"),
                                      ("max_tick_step=0", "max_tick_step")])
def test_serve_refuses_bad_limits_before_loading_anything(arg, msg):
    from remac_ft.config.loader import ConfigError
    from remac_ft.deploy.cli import cmd_serve

    with pytest.raises(ConfigError, match=msg):
        cmd_serve(["ckpt=/nonexistent/run", arg])  # the checkpoint is never opened
