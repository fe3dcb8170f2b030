"""The real-time runner: actions flow every tick, injected latency shows up in d, no deadlock.

No speed assertions: the only time-based check is a lower bound (a chunk delayed by a
sleep of L seconds cannot be used less than L / dt ticks after its query).
"""

import numpy as np
import pytest

from remac_ft.envs.aloha import AlohaEnv, state_dim
from remac_ft.execution.realtime import RealtimeRunner, SimRobot
from remac_ft.execution.strategies import make_strategy
from remac_ft.execution.toy import ClockPolicy, TickRobot, identity_stats
from remac_ft.policies.runner import PolicyRunner


def _strategy(name, pol):
    r = PolicyRunner(pol, identity_stats(pol.shape_meta.state_dim, pol.action_dim))
    return make_strategy(name, r, r)


def test_chunks_switch_at_measured_delay_with_injected_latency():
    robot = TickRobot()
    pol = ClockPolicy(16)
    runner = RealtimeRunner(robot, _strategy("remac", pol), horizon=8, injected_latency=0.1)
    log = runner.run(60)
    assert len(robot.sent) == len(log.actions) == 60
    assert len(log.queries) >= 3  # the first chunk and at least two arrivals
    assert all(d >= 5 for d in log.measured_delays)  # 0.1 s / 0.02 s
    assert log.queries[0]["estimate"] == 0
    assert all(q["estimate"] >= 5 for q in log.queries[1:])  # window max of measured delays
    used = {q["tick"]: q["used"] for q in log.queries}
    held = 0
    for t, a in enumerate(robot.sent):
        # ClockPolicy: entry t - tq of the chunk queried at tick tq is 100 tq + t - tq, so
        # (a - t) / 99 names the query; a tick the chunk ran out on (starved) repeats the
        # previous action instead, whose (a - t) / 99 is tq - 1/99, never an integer
        tq = (a[0] - t) / 99
        if tq == int(tq):
            tq = int(tq)
            assert tq in used and used[tq] <= t and t - tq < 16, t
            assert tq == max(k for k, u in used.items() if u <= t), t  # the latest arrived chunk
        else:
            assert t > 0 and np.array_equal(a, robot.sent[t - 1]), t
            held += 1
    assert held == log.starved  # every starved tick held the last action, and only those
    # the prefix sent with a query is the current chunk's remaining actions
    call = pol.calls[1]
    tq, s = int(call["t"][0]), int(call["t"][0])  # second query, current chunk is the first (offset 0)
    pre = call["prefix"][0, :, 0].numpy()
    np.testing.assert_allclose(pre[: 16 - s], np.arange(s, 16))
    np.testing.assert_array_equal(pre[16 - s:], 0)
    assert call["delay"] == log.queries[1]["estimate"] and tq >= 8


@pytest.mark.parametrize("carry", [True, False])
def test_the_next_episode_continues_from_the_delays_the_last_one_measured(carry):
    # one robot, two episodes: with carry the second starts from the first's window (and
    # records it, for the replay); without, from its prior, the cold start excluded again
    pol = ClockPolicy(16)
    runner = RealtimeRunner(TickRobot(), _strategy("remac", pol), horizon=8, injected_latency=0.1, carry=carry)
    first = runner.run(40)
    measured = [q["delay"] for q in first.queries[1:]]
    assert len(measured) >= 2 and "carried" not in first.estimator
    runner.robot = TickRobot()
    second = runner.run(40)
    if carry:
        assert second.estimator["carried"]["seen"] == len(measured)
        assert second.estimator["carried"]["history"] == measured[1:]  # the first episode's cold start is out
        assert second.estimator["carried"]["recent"] == measured
    else:
        assert "carried" not in second.estimator


def test_sim_robot_runs_on_the_clock():
    env = AlohaEnv("transfer_cube")
    pol = ClockPolicy(8, state_dim=state_dim("transfer_cube", "state"), action_dim=14, clock=0.0)
    robot = SimRobot(env, seed=3)
    log = RealtimeRunner(robot, _strategy("naive", pol), horizon=4, injected_latency=0.05).run(40)
    assert len(robot.rewards) == 40 and env.t == 40
    assert len(log.queries) >= 2 and all(d >= 3 for d in log.measured_delays)


def test_policy_failure_is_raised_not_hung():
    pol = ClockPolicy(8)
    runner = RealtimeRunner(TickRobot(), _strategy("naive", pol), horizon=2, timeout_s=5)

    class Flaky(TickRobot):
        def send_action(self, a):
            super().send_action(a)
            if len(self.sent) == 1:
                pol.fail = True

    runner.robot = Flaky()
    with pytest.raises(RuntimeError, match="inference failed"):
        runner.run(50)


def test_rejects_sync_and_te():
    pol = ClockPolicy(8)
    for name in ("sync", "te"):
        with pytest.raises(ValueError, match="latest-chunk"):
            RealtimeRunner(TickRobot(), _strategy(name, pol), horizon=2)


def test_adaptive_schedule_keeps_the_wall_clock_loop_fed():
    # P = 8, h = 6, 70 ms per chunk (d >= 4 ticks): querying every 6 ticks runs the chunk out
    # (6 + 4 > 8) every cycle; the adaptive schedule queries at P - recent max - 1 instead.
    # (Only a comparison: the absolute counts depend on the machine's load.)
    out = {}
    for adaptive in (False, True):
        pol = ClockPolicy(8)
        log = RealtimeRunner(TickRobot(), _strategy("remac", pol), horizon=6, injected_latency=0.07,
                             adaptive=adaptive).run(100)
        out[adaptive] = log
        assert log.starved == len(log.starved_ticks)
    assert out[False].starved >= 10 and out[True].starved < out[False].starved / 2, (
        out[False].starved, out[True].starved)
    assert min(q["tick"] - p["tick"] for p, q in zip(out[True].queries[1:], out[True].queries[2:])) < 6
