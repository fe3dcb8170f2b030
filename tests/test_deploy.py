"""`remac-ft serve` + the robot client over loopback (127.0.0.1 only; every wait is bounded).

The in-process tests serve ``ClockPolicy`` (a chunk's entry j for an observation t is
100 t + j), so an executed action names the query tick and the chunk entry behind it.
The subprocess test serves a tiny random flow checkpoint with the real CLI, kills it
mid-episode and starts it again.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import grpc
import numpy as np
import pytest

from remac_ft.checkpoint import save_policy, weights_fingerprint
from remac_ft.deploy import policy_pb2 as pb
from remac_ft.deploy.client import Refused, RobotClient, robot_spec
from remac_ft.deploy.server import PolicyServer, ServedPolicy
from remac_ft.deploy.wire import DTYPES, PROTOCOL, encode
from remac_ft.execution.strategies import make_strategy
from remac_ft.execution.toy import ClockPolicy, TickRobot, identity_stats
from remac_ft.policies.runner import PolicyRunner

P, D = 16, 2
LAYOUT = "toy:clock(1)"
ROOT = Path(__file__).resolve().parent.parent


def served(method="remac", **kw):
    pol = ClockPolicy(P, state_dim=1, action_dim=D, **kw)
    runner = PolicyRunner(pol, identity_stats(1, D))
    # the clock's actions are 100 t in normalized units by design: its value bounds are off
    # (tests/test_serve_hardening.py checks them)
    return ServedPolicy(make_strategy(method, runner, runner), LAYOUT, 0.02, weights_fingerprint(pol.state_dict()),
                        max_input_z=None, max_action_z=None), pol


def spec(**over):
    s = pb.RobotSpec(action_dim=D, state_dim=1, state_layout=LAYOUT, control_period_s=0.02)
    for k, v in over.items():
        setattr(s, k, v)
    return s


@pytest.fixture
def server():
    srv = []

    def start(method="remac", token=None, max_message_bytes=16 * 1024 * 1024, **kw):
        sp, pol = served(method, **kw)
        s = PolicyServer(sp, "127.0.0.1", 0, token=token, max_message_bytes=max_message_bytes, log=lambda m: None)
        srv.append(s)
        return s, pol

    yield start
    for s in srv:
        s.stop(None)


def client(srv, **kw):
    kw.setdefault("connect_timeout_s", 10.0)
    return RobotClient(srv.address, kw.pop("spec", spec()), **kw)


def chunk_tick(a, t):
    """ClockPolicy: the action executed at tick t from the chunk queried at tick tq is
    100 tq + (t - tq) = 99 tq + t."""
    return (a[0] - t) / 99


def test_one_episode_end_to_end(server):
    srv, pol = server()
    robot, c = TickRobot(), client(srv, horizon=8, injected_latency=0.05)
    try:
        log = c.run(robot, 80, seed=1)
    finally:
        c.close()
    assert len(robot.sent) == len(log.actions) == 80
    assert len(log.queries) >= 5 and log.starved == 0 and log.late == 0
    assert all(d >= 3 for d in log.measured_delays)  # 0.05 s of injected latency = 2.5 ticks
    used = {q["tick"]: q["used"] for q in log.queries}
    for t, a in enumerate(robot.sent):  # every action is entry t - tq of a chunk in use since <= t
        tq = chunk_tick(a, t)
        assert tq == int(tq) and int(tq) in used and used[int(tq)] <= t
    assert all(q["compute_s"] >= 0 for q in log.queries)


def test_prefix_and_delay_arrive_exactly_as_sent(server):
    srv, pol = server()
    srv.servicer.record = True
    c = client(srv, horizon=6, injected_latency=0.06)
    try:
        log = c.run(TickRobot(), 70, seed=0)
    finally:
        c.close()
    got = srv.servicer.received[c.hello.session_id][1:]  # [0] is the first chunk (no prefix)
    assert len(got) == len(log.sent) >= 4
    assert any(s["delay"] > 0 for s in log.sent)
    for s, r in zip(log.sent, got):
        assert (r["tick"], r["delay"], r["prefix_len"], r["horizon"]) == (s["tick"], s["delay"], s["prefix_len"],
                                                                          s["horizon"])
        assert r["prefix"].tobytes() == s["prefix"].astype(np.float32).tobytes()
        assert r["state"][0] == s["tick"]
    # and the policy was given that delay and that prefix (identity statistics: raw = normalized)
    calls = pol.calls[1:]
    for s, call in zip(log.sent, calls):
        assert call["delay"] == s["delay"]
        pre = call["prefix"][0].numpy()
        np.testing.assert_array_equal(pre[: s["prefix_len"]], s["prefix"][: s["prefix_len"]])
        np.testing.assert_array_equal(pre[s["prefix_len"]:], 0)
    # the estimate is DelayEstimator's on the delays measured before each query (the first
    # chunk's latency as the prior), under the consumption bound (the prefix's real rows)
    from remac_ft.execution.estimate import DelayEstimator

    assert log.estimator["prior"] >= 3
    for s in log.sent:
        est = DelayEstimator(prior=log.estimator["prior"])
        for q in log.queries[1:]:
            if q["used"] <= s["tick"]:
                est.observe(q["delay"])
        assert s["delay"] == min(est.estimate(), s["prefix_len"], P - s["horizon"])
        # rows past the real ones carry the last real action, not zeros
        np.testing.assert_array_equal(s["prefix"][s["prefix_len"]:], np.broadcast_to(
            s["prefix"][s["prefix_len"] - 1], s["prefix"][s["prefix_len"]:].shape))


def test_handshake_refuses_a_mismatched_robot(server):
    srv, _ = server()
    with pytest.raises(Refused, match=r"action_dim: the robot sends 3-dim actions, the policy produces 2"):
        client(srv, spec=spec(action_dim=3)).connect()
    with pytest.raises(Refused, match=r"state_layout.*control_period_s"):
        client(srv, spec=spec(state_layout="toy:other(1)", control_period_s=0.05)).connect()
    with pytest.raises(Refused, match="fingerprint"):
        client(srv, spec=spec(fingerprint="0123456789abcdef")).connect()
    assert client(srv).connect().chunk_size == P  # a matching robot is accepted


def test_wrong_token_is_refused(server):
    srv, _ = server(token="s3cret")
    with pytest.raises(Refused, match="token"):
        client(srv, token="guess").connect()
    with pytest.raises(Refused, match="token"):
        client(srv).connect()
    c = client(srv, token="s3cret")
    assert c.connect().session_id
    bad = pb.ChunkRequest(session_id=c.hello.session_id, tick=0, state=encode(np.zeros(1)), horizon=8)
    with pytest.raises(grpc.RpcError) as ex:  # every call is checked, not just the handshake
        RobotClient(srv.address, spec(), token="guess").stub.Predict(bad, timeout=5)
    assert ex.value.code() == grpc.StatusCode.UNAUTHENTICATED


def test_malformed_requests_get_errors_and_the_server_keeps_serving(server):
    srv, _ = server(max_message_bytes=64 * 1024)
    c = client(srv)
    sid = c.connect().session_id
    good_prefix = encode(np.zeros((P, D)))

    def req(**kw):
        base = dict(session_id=sid, tick=5, state=encode(np.array([5.0])), horizon=8)
        base.update(kw)
        return pb.ChunkRequest(**base)

    nan = encode(np.array([np.nan]))
    cases = {
        "state: shape (2,), expected (1)": req(state=encode(np.zeros(2))),
        "state: dtype 'float64'": req(state=pb.Tensor(dtype="float64", shape=[1], data=np.zeros(1).tobytes())),
        "state: 3 bytes for shape (1,)": req(state=pb.Tensor(dtype="float32", shape=[1], data=b"abc")),
        "state: holds NaN": req(state=nan),
        "prefix: shape (3, 2)": req(prefix=encode(np.zeros((3, D))), prefix_len=3, delay=1),
        "delay: 9, must be in [0, P - horizon = 8]": req(prefix=good_prefix, prefix_len=8, delay=9),
        "horizon: 0": req(horizon=0),
        "chain_tick: 5, must be 0 or in (0, tick = 5)": req(prefix=good_prefix, prefix_len=8, delay=2, chain_tick=5),
        "chain_tick: 3, must be 0 or in (0, tick = 5) and come with a prefix": req(chain_tick=3),
        "unknown session": req(session_id="nope"),
    }
    for msg, r in cases.items():
        with pytest.raises(grpc.RpcError) as ex:
            c.stub.Predict(r, timeout=5)
        assert msg in ex.value.details(), (msg, ex.value.details())
        assert ex.value.code() in (grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.FAILED_PRECONDITION)
    # bytes that are not a ChunkRequest at all, and a message over max_message_bytes
    raw = c.channel.unary_unary("/remac_ft.deploy.v1.PolicyService/Predict")
    with pytest.raises(grpc.RpcError):
        raw(b"\xff\xff\xff\xff garbage", timeout=5)
    big = req(state=pb.Tensor(dtype="float32", shape=[40000], data=bytes(160000)))
    with pytest.raises(grpc.RpcError) as ex:
        c.stub.Predict(big, timeout=5)
    assert ex.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    reply = c.stub.Predict(req(), timeout=5)  # still serving
    chunk = np.frombuffer(reply.chunk.data, dtype=DTYPES["float32"]).reshape(P, D)
    np.testing.assert_allclose(chunk[:, 0], 500 + np.arange(P))
    assert srv.servicer.errors >= len(cases) - 1
    c.close()


@pytest.mark.parametrize("inflight", [1, 3])
def test_late_chunk_is_discarded(server, inflight):
    srv, _ = server()
    # the reply to query 1 (the first after the initial chunk) is held back 0.6 s "in the network";
    # one in flight: after retry_after the client asks again and executes that answer; pipelined:
    # the next queries go out on schedule; either way the held one then arrives late
    c = client(srv, horizon=4, retry_after_s=0.15, injected_latency=lambda n: 0.6 if n == 1 else 0.0,
               inflight=inflight)
    robot = TickRobot()
    try:
        log = c.run(robot, 60, seed=0)
    finally:
        c.close()
    assert log.late >= 1 and (log.retries >= 1 or inflight > 1)
    late_tick = log.sent[0]["tick"]
    assert late_tick not in [q["tick"] for q in log.queries]
    assert all(chunk_tick(a, t) != late_tick for t, a in enumerate(robot.sent))
    assert len(robot.sent) == 60


def test_two_robots_at_once_are_each_served_their_own_chunks(server):
    srv, pol = server()
    robots, logs = [TickRobot(), TickRobot()], [None, None]

    def go(i):
        c = client(srv, horizon=8, injected_latency=0.03)
        try:
            logs[i] = c.run(robots[i], 50, seed=i)
        except BaseException as ex:  # shown by the assertion below
            logs[i] = ex
        finally:
            c.close()

    th = [threading.Thread(target=go, args=(i,)) for i in range(2)]
    [t.start() for t in th]
    [t.join(30) for t in th]
    for r, log in zip(robots, logs):
        assert hasattr(log, "queries"), log
        assert len(r.sent) == 50 and len(log.queries) >= 3, (len(r.sent), log.queries)
        used = {q["tick"] for q in log.queries}
        bad = [(t, chunk_tick(a, t)) for t, a in enumerate(r.sent) if chunk_tick(a, t) not in used]
        assert not bad, (bad, log.queries)


def test_a_robot_over_max_sessions_is_refused_with_a_message():
    sp, _ = served()
    srv = PolicyServer(sp, "127.0.0.1", 0, max_sessions=1, log=lambda m: None)
    try:
        first = client(srv)
        first.connect()
        with pytest.raises(Refused, match=r"server busy: 1 robots connected \(max_sessions=1\)"):
            client(srv).connect()
        first.close()  # Bye frees the slot
        client(srv).connect()
    finally:
        srv.stop(None)


@pytest.mark.parametrize("inflight", [1, 3])
def test_server_killed_in_process_client_holds_and_resumes(server, inflight):
    srv, _ = server()
    port = srv.port
    robot = TickRobot()
    c = client(srv, horizon=4, retry_after_s=0.3, backoff=(0.05, 0.2), inflight=inflight)
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("log", c.run(robot, 150, seed=0)))
    th.start()
    time.sleep(0.5)
    srv.stop(None)  # every open call fails, the session table is gone
    time.sleep(0.8)
    sp, _ = served()
    srv2 = PolicyServer(sp, "127.0.0.1", port, log=lambda m: None)
    try:
        th.join(20)
    finally:
        srv2.stop(None)
        c.close()
    log = out["log"]
    assert len(robot.sent) == 150
    assert len(log.faults) == 1 and log.faults[0]["end_tick"] is not None
    f = log.faults[0]
    assert f["ticks_held"] >= 10 and f["recover_s"] > 0.2  # the server was gone for 0.8 s
    assert log.queries[-1]["used"] > f["end_tick"] - 1  # chunks flow again after the restart
    held = np.array(robot.sent[f["end_tick"] - f["ticks_held"]: f["end_tick"]])
    assert (held == held[0]).all()  # held, never jumped


def test_generated_code_matches_the_proto(tmp_path):
    from remac_ft.deploy import regen

    regen.main(["--out", str(tmp_path)])
    for name in regen.OUTPUTS:
        assert (tmp_path / name).read_text() == (ROOT / "remac_ft" / "deploy" / name).read_text(), (
            f"{name} is stale: run `python -m remac_ft.deploy.regen`")


def test_no_pickle_on_either_side():
    import ast

    banned = {"pickle", "cPickle", "dill", "cloudpickle", "marshal", "shelve"}
    for f in (ROOT / "remac_ft" / "deploy").glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                assert not {a.name.split(".")[0] for a in node.names} & banned, f
            if isinstance(node, ast.ImportFrom):
                assert (node.module or "").split(".")[0] not in banned, f
            if isinstance(node, ast.Call):
                name = ast.unparse(node.func)
                assert name not in ("torch.load", "np.load", "numpy.load"), (f, name)
                assert not any(k.arg == "allow_pickle" for k in node.keywords), f


# ------------------------------------------------------------------------- the real CLI, killed mid-episode

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(ckpt, port, **popen) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "remac_ft.cli", "serve", f"ckpt={ckpt}", "method=naive",
                             f"port={port}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True,
                            **popen)


def _tiny_flow_run(tmp_path) -> Path:
    """A run directory holding a tiny untrained flow base for the ALOHA transfer cube's shapes."""
    from remac_ft.policies.base import ShapeMeta
    from remac_ft.policies.registry import build_policy

    pol = build_policy("flow", {"chunk_size": 8, "dim": 16, "num_heads": 2, "num_layers": 1, "num_steps": 2},
                       ShapeMeta(35, 14))
    save_policy(tmp_path / "run" / "base", pol, identity_stats(35, 14))
    return tmp_path / "run"


@pytest.mark.slow
def test_cli_server_killed_mid_episode_client_holds_reconnects_and_continues(tmp_path):
    from remac_ft.envs.aloha import AlohaEnv
    from remac_ft.execution.realtime import SimRobot

    run = _tiny_flow_run(tmp_path)
    port = _free_port()
    procs = [_serve(run, port)]
    env = AlohaEnv("transfer_cube")
    robot = SimRobot(env, seed=2_000_000_000)
    c = RobotClient(f"127.0.0.1:{port}", robot_spec("transfer_cube"), horizon=4, retry_after_s=0.5,
                    backoff=(0.05, 0.25), connect_timeout_s=60)
    stop, out = threading.Event(), {}
    th = threading.Thread(target=lambda: out.setdefault("log", c.run(robot, 3000, seed=0, stop=stop)))
    try:
        th.start()
        deadline = time.time() + 60
        while (c.log is None or len(c.log.queries) < 3) and time.time() < deadline:
            time.sleep(0.05)
        assert c.log is not None and len(c.log.queries) >= 3, "no chunks from the server"
        procs[0].kill()  # SIGKILL: no goodbye
        procs[0].wait(10)
        time.sleep(0.5)
        procs.append(_serve(run, port))
        deadline = time.time() + 60
        while not (c.log.faults and len(c.log.queries) > 3 + 3) and time.time() < deadline:
            time.sleep(0.05)
        stop.set()
        th.join(20)
        assert not th.is_alive()
        log = out["log"]
        assert len(log.faults) >= 1 and log.faults[0]["end_tick"] is not None, log.faults
        f = log.faults[0]
        assert f["ticks_held"] > 0 and len(robot.rewards) == len(log.actions)
        held = np.array(log.actions[f["end_tick"] - f["ticks_held"]: f["end_tick"]])
        assert (held == held[0]).all()
        assert sum(q["used"] > f["end_tick"] - 1 for q in log.queries) >= 3  # it continued
        procs[1].send_signal(signal.SIGINT)  # Ctrl-C: clean stop
        text, _ = procs[1].communicate(timeout=20)
        assert procs[1].returncode == 0 and "stopped" in text, text
    finally:
        stop.set()
        c.close()
        env.close()
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)


@pytest.mark.slow
def test_cli_server_stops_on_ctrl_c_even_when_started_with_sigint_ignored(tmp_path):
    """A server started in the background by a script inherits SIGINT ignored; Ctrl-C
    (SIGINT) must still stop it cleanly, as SIGTERM does."""
    p = _serve(_tiny_flow_run(tmp_path), _free_port(), preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        first = p.stdout.readline()  # blocks until it listens (or dies)
        assert "listening on" in first, first + p.stdout.read()
        p.send_signal(signal.SIGINT)
        text, _ = p.communicate(timeout=20)
        assert p.returncode == 0 and "stopped" in text, text
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)


@pytest.mark.slow
def test_cli_robot_stops_on_ctrl_c_even_when_started_with_sigint_ignored(tmp_path):
    """`remac-ft robot` started with SIGINT ignored (a background job of a script): Ctrl-C
    still ends it after the current tick, with the finished episodes (and their delay
    traces, replayable) written and exit code 130."""
    from remac_ft.execution.traces import load_trace

    port = _free_port()
    server = _serve(_tiny_flow_run(tmp_path), port)
    out = tmp_path / "robot.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    robot = None
    try:
        assert "listening on" in server.stdout.readline()
        robot = subprocess.Popen([sys.executable, "-m", "remac_ft.cli", "robot", f"server=127.0.0.1:{port}",
                                  "episodes=50", "episode_len=40", "h=4", f"out={out}"],
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True,
                                 preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
        lines = []
        deadline = time.time() + 120
        while time.time() < deadline:
            line = robot.stdout.readline()
            lines.append(line)
            if not line or line.startswith("episode 1/50"):
                break
        assert lines[-1].startswith("episode 1/50"), "".join(lines)
        robot.send_signal(signal.SIGINT)
        text, _ = robot.communicate(timeout=30)
        assert robot.returncode == 130, "".join(lines) + text
        res = json.loads(out.read_text())
        assert res["interrupted"] and 1 <= len(res["episodes"]) < 50
        assert res["rows"][0]["episodes"] == len(res["episodes"])
        trace = load_trace(out)
        assert len(trace.episodes) == len(res["episodes"]) and all(e.delays for e in trace.episodes)
    finally:
        for p in (robot, server):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(10)
