"""A2C2's head in `remac-ft robot` (the networked client): every tick's commanded action is
the head's correction of the planned one from that tick's observation, at the simulator's
index; the prefix stays the plan; a server with another policy is refused; a non-finite
correction never reaches the robot.

The in-process tests serve ``ClockPolicy`` over loopback at a 50 ms control period (slow
enough that a loaded 2-core machine neither starves the queue nor splices late; the delays
stay >= 3 ticks through the 120 ms injected latency) (an action names the query tick and
the chunk entry behind it: 100 q + j) to ``TickRobot`` (state = the tick); the last one trains
a tiny head on a smoke-size run and drives the ALOHA simulator through `run_robot`.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from remac_ft.a2c2.head import A2C2Head
from remac_ft.a2c2.robot import RobotHead
from remac_ft.a2c2.runner import HeadRunner
from remac_ft.deploy.client import Refused, RobotClient
from remac_ft.deploy.server import PolicyServer
from remac_ft.execution.toy import TickRobot, identity_stats
from test_deploy import D, P, served, spec

PERIOD_S, LATENCY_S = 0.05, 0.12


def random_head(seed=0):
    torch.manual_seed(seed)
    head = A2C2Head(1, D, P, hidden=(16, 16))
    with torch.no_grad():
        head.out.weight.normal_(0, 0.5)
        head.out.bias.normal_(0, 0.5)
    return head.eval()


def robot_head(fingerprint, method="a2c2", seed=0):
    return RobotHead(method, HeadRunner(random_head(seed), identity_stats(1, D)), fingerprint,
                     Path("run/a2c2/base"))


@pytest.fixture
def clock_server():
    srv = []

    def start(method="naive"):
        sp, pol = served(method)
        sp = dataclasses.replace(sp, control_period_s=PERIOD_S)
        s = PolicyServer(sp, "127.0.0.1", 0, log=lambda m: None)
        srv.append(s)
        return s, sp

    yield start
    for s in srv:
        s.stop(None)


def drive(srv, head, steps=60, h=6, seed=0):
    robot = TickRobot()
    c = RobotClient(srv.address, spec(control_period_s=PERIOD_S), horizon=h, injected_latency=LATENCY_S, retry_after_s=5.0,
                    connect_timeout_s=10.0, head=head)
    try:
        log = c.run(robot, steps, seed=seed)
    finally:
        c.close()
    return robot, log


def expected(head, t, q):
    """The corrected action at tick t from the chunk queried at tick q (entry j = t - q)."""
    j = t - q
    with torch.no_grad():
        return head.runner.head.correct(torch.tensor([[float(t)]]), torch.full((1, D), 100.0 * q + j),
                                        torch.tensor([j])).numpy()[0]


def test_robot_commands_the_heads_correction_of_every_planned_action(clock_server):
    srv, sp = clock_server()
    head = robot_head(sp.fingerprint)
    robot, log = drive(srv, head)
    assert len(robot.sent) == 60 and log.starved == 0 and log.late == 0 and log.retries == 0
    assert any(q["delay"] >= 3 for q in log.queries[1:])  # stale rows were executed
    for t, (a, cid) in enumerate(zip(robot.sent, log.chunk_ids)):
        q = log.queries[cid]["tick"]
        np.testing.assert_allclose(a, expected(head, t, q), rtol=1e-5, atol=1e-4)
        assert not np.allclose(a, 100.0 * q + (t - q))  # the head changed it
    # the prefix sent with every query is the plan (ClockPolicy's 100 q + j rows), not the corrections
    assert len(log.sent) >= 5
    for s in log.sent:
        q, r = log.queries[log.chunk_ids[s["tick"]]]["tick"], np.arange(s["prefix_len"])
        np.testing.assert_array_equal(s["prefix"][: s["prefix_len"], 0], 100.0 * q + (s["tick"] - q) + r)
    # the head's time per corrected tick is in the episode's record
    summ = log.summary()
    assert len(summ["head_ms"]) == 60 and summ["head_fallbacks"] == 0 and 0 < summ["head_ms_p50"] < 20
    json.dumps(summ)


def test_the_index_shift_by_staleness_is_the_simulators(clock_server, tmp_path):
    """The client's recorded delay trace replayed by the simulated executor with the same head
    commands the same actions, tick for tick: both index the stale rows of the previous chunk
    by their own position (h..h+d-1), not from the new chunk's start."""
    from remac_ft.execution.executor import run_episodes
    from remac_ft.execution.strategies import make_strategy
    from remac_ft.execution.toy import ClockEnv, ClockPolicy
    from remac_ft.execution.traces import load_trace
    from remac_ft.policies.runner import PolicyRunner

    srv, sp = clock_server()
    head = robot_head(sp.fingerprint, seed=3)
    robot, log = drive(srv, head, steps=70, h=6, seed=4)
    assert log.late == 0 and log.retries == 0 and log.superseded == 0
    s = log.summary()
    f = tmp_path / "robot.json"
    f.write_text(json.dumps({"episodes": [{"seed": 4, "trace": s["trace"], "estimator": s["estimator"]}]}))
    env = ClockEnv()
    runner = PolicyRunner(ClockPolicy(P, state_dim=1, action_dim=D), identity_stats(1, D))
    run_episodes(env, make_strategy("a2c2", runner, heads={"base": head.runner}), [4], horizon=6,
                 delay=int(np.median(s["measured_delays"])), episode_len=70, delay_model="replay",
                 trace=load_trace(f))
    np.testing.assert_allclose(env.actions[:, 0], np.stack(robot.sent), rtol=1e-6, atol=1e-4)


def test_a_server_with_another_policy_or_method_is_refused(clock_server):
    srv, sp = clock_server()
    with pytest.raises(Refused, match=r"trained on the policy with fingerprint 00ff.*serves fingerprint "
                                      + sp.fingerprint + r".*remac-ft serve ckpt=run method=naive"):
        drive(srv, robot_head("00ff00ff00ff00ff"))
    srv2, sp2 = clock_server("remac")  # the same weights, but REMAC's chunks: not what a2c2 corrects
    with pytest.raises(Refused, match=r"method=a2c2 corrects the chunks of method naive, the server serves remac"):
        drive(srv2, robot_head(sp2.fingerprint))


def test_a_non_finite_correction_never_reaches_the_robot(clock_server):
    srv, sp = clock_server()
    head = robot_head(sp.fingerprint)

    def bad(obs, actions, index):  # NaN / inf on every third chunk position, +1 elsewhere
        out = actions + 1.0
        out[index % 3 == 0] = np.nan
        out[index % 3 == 1, 0] = np.inf
        return out

    head.runner.correct = bad
    robot, log = drive(srv, head, steps=40)
    sent = np.stack(robot.sent)
    assert np.isfinite(sent).all()
    fell = set(log.correct_fallback_ticks)
    for t, (a, cid) in enumerate(zip(robot.sent, log.chunk_ids)):
        q = log.queries[cid]["tick"]
        j = t - q
        np.testing.assert_array_equal(a, 100.0 * q + j + (0 if j % 3 in (0, 1) else 1))  # the plan where not finite
        assert (t in fell) == (j % 3 in (0, 1))
    assert log.summary()["head_fallbacks"] == len(fell) > 0


def test_robot_cli_runs_a_trained_head_against_the_served_run(tc_demos, tmp_path, monkeypatch):
    """A head trained a few steps on a smoke run: `run_robot method=a2c2 ckpt=RUN` binds to the
    server serving that run's base (naive) and corrects every tick with it; a server with
    another policy is refused before the first query."""
    import remac_ft.a2c2.robot as robot_mod
    from remac_ft.a2c2.train import run_a2c2
    from remac_ft.config.loader import ConfigError, load_config
    from remac_ft.deploy.cli import ROBOT_KEYS, DeployError, _robot_head, run_robot
    from remac_ft.deploy.server import load_served
    from remac_ft.training.pretrain import run_pretrain
    from test_deploy import _tiny_flow_run

    run = tmp_path / "run"
    cfg = load_config(["recipe=flow_transfer_cube", "smoke=true", f"data.dir={tc_demos}", f"run_dir={run}",
                       "logger=none", "data.episodes=2", "pretrain.max_steps=4", "a2c2.train.max_steps=6",
                       "a2c2.train.optim.lr=1e-2", "a2c2.train.optim.warmup_steps=1", "remac.method=a2c2"],
                      command="fit")
    run_pretrain(cfg)
    run_a2c2(cfg)
    head = robot_mod.load_robot_head(run, "a2c2")
    assert head.runner.head.out.weight.abs().sum() > 0  # trained, no longer the identity
    calls = []
    original = robot_mod.load_robot_head

    def load_spied(*a, **kw):  # record every correction the loop asks for
        # a 6-step head at lr 1e-2 on 2 episodes (near-constant joints: std at its floor) leaves
        # the max_action_z bound; the bound has its own test, this one checks the application
        h = original(*a, **{**kw, "max_action_z": None})
        correct = h.runner.correct

        def spy(obs, actions, index):
            out = correct(obs, actions, index)
            calls.append((obs["state"].copy(), actions.copy(), index.copy(), out.copy()))
            return out

        h.runner.correct = spy
        return h

    monkeypatch.setattr(robot_mod, "load_robot_head", load_spied)
    rc = {k: d for k, (_, d) in ROBOT_KEYS.items()}
    rc.update(episodes=1, episode_len=25, h=4, method="a2c2", ckpt=str(run), connect_timeout=20.0,
              out=str(tmp_path / "robot.json"))
    sp = load_served(str(run), "naive")
    assert sp.fingerprint == head.fingerprint  # the server's handshake fingerprint is the head's binding
    srv = PolicyServer(sp, "127.0.0.1", 0, log=lambda m: None)
    try:
        res = run_robot({**rc, "server": srv.address}, log=lambda m: None)
    finally:
        srv.stop(None)
    row, ep = res["rows"][0], res["episodes"][0]
    assert row["method"] == "a2c2" and row["served_method"] == "naive" and row["head_fallbacks"] == 0
    assert len(ep["head_ms"]) == len(calls) == 25 - ep["starved"] and row["head_ms_p50"] > 0
    for s, a, j, out in calls:  # each output is the head's correction at that tick's observation and index
        np.testing.assert_allclose(out, head.runner.correct({"state": s}, a, j), rtol=1e-5, atol=1e-6)
        assert not np.allclose(out, a)
    assert int(calls[0][2][0]) == 0  # the first chunk's first entry (the index rule itself: the clock tests)
    # another policy behind the server (same shapes, other weights): refused before any query
    other_run = _tiny_flow_run(tmp_path / "other")
    other = PolicyServer(load_served(str(other_run), "naive"), "127.0.0.1", 0, log=lambda m: None)
    try:
        with pytest.raises(DeployError, match=r"trained on the policy with fingerprint " + head.fingerprint):
            run_robot({**rc, "server": other.address, "out": str(tmp_path / "refused.json")}, log=lambda m: None)
    finally:
        other.stop(None)
    # the robot-side checks that need no server
    with pytest.raises(ConfigError, match="only A2C2's head"):
        _robot_head({**rc, "method": "remac"})
    with pytest.raises(ConfigError, match="needs ckpt=RUN"):
        _robot_head({**rc, "ckpt": None})
    with pytest.raises(ConfigError, match="drop fingerprint="):
        _robot_head({**rc, "fingerprint": "abcd"})
    with pytest.raises(DeployError, match="a2c2.on=remac"):
        _robot_head({**rc, "method": "remac+a2c2"})


def test_a_finite_but_far_correction_comes_back_nan_so_the_planned_action_is_sent():
    """The robot-side head keeps the server's chunk bound: a corrected row further than
    max_action_z standard deviations from the action mean is marked NaN (the tick loop then
    commands the planned action and counts the tick); rows inside the bound pass unchanged."""
    head = robot_head("f")
    planned = np.zeros((3, D))
    obs = {"state": np.zeros((3, 1))}
    ok = head.correct(obs, planned, np.array([0, 1, 2]))
    assert np.isfinite(ok).all()
    head.max_action_z = float(np.abs(ok).max()) / 2  # identity stats: z = the action itself
    far = head.correct(obs, planned, np.array([0, 1, 2]))
    rows = (np.abs(ok) > head.max_action_z).any(axis=1)
    assert rows.any() and np.isnan(far[rows]).all() and np.allclose(far[~rows], ok[~rows])
