"""Pipelined queries (``inflight`` > 1) and chained prefixes (issue 29: chunks that never run out).

With one query in flight a chunk of P actions runs out whenever two consecutive delays sum
past P; with several in flight the next query goes out on schedule and the policy side
builds its prefix from the chunks it already answered (``execution.chain``). Synthetic
traces and the toy clock policy (entry j of the chunk queried at tick q is 100 q + j, so an
action names the query behind it); the served test goes over loopback gRPC.
"""

import json

import numpy as np
import pytest

from remac_ft.execution.chain import PlanChain
from remac_ft.execution.executor import run_episodes
from remac_ft.execution.schedule import ChunkQueue
from remac_ft.execution.strategies import make_strategy
from remac_ft.execution.toy import ClockEnv, ClockPolicy, TickRobot, identity_stats
from remac_ft.execution.traces import TraceError, load_trace
from remac_ft.policies.runner import PolicyRunner

P = 8


def _strategy(name, pol):
    r = PolicyRunner(pol, identity_stats(1, pol.action_dim))
    return make_strategy(name, r, r)


def _trace(tmp_path, delays, **settings):
    rec = [{"tick": 0, "used": 0, "delay": 0}] + [{"tick": 0, "used": 0, "delay": d} for d in delays]
    est = {"window": 20, "quantile": 0.95, "cold_start": 1, "adaptive": True, "prior": delays[0], **settings}
    path = tmp_path / "trace.json"
    path.write_text(json.dumps({"episodes": [{"seed": 1, "trace": rec, "estimator": est}]}))
    return load_trace(path)


def _replay(tmp_path, delays, h=4, steps=120, method="remac", **settings):
    env, pol = ClockEnv(), ClockPolicy(P)
    log = run_episodes(env, _strategy(method, pol), [1], horizon=h, delay=0, episode_len=steps,
                       delay_model="replay", trace=_trace(tmp_path, delays, **settings))[0]
    return log, env.actions[:, 0, 0], pol


def test_plan_chain_replaces_the_rows_the_pending_chunks_will_replace():
    plan = PlanChain()
    robot = np.arange(10, 18, dtype=float)[:, None]  # the robot's rows for ticks 10..17 (P = 8)
    plan.record(4, 3, np.full((P, 1), -1.0))  # answered, older than the chain: the robot has it
    plan.record(6, 5, 600 + np.arange(P, dtype=float)[:, None])  # pending: switch at tick 6 + 5 = 11
    plan.record(9, 4, 900 + np.arange(P, dtype=float)[:, None])  # pending: switch at 13
    out = plan.prefix(10, 6, robot)
    # tick 10: the robot's row; 11, 12: chunk 6's entries 5, 6; 13..16: chunk 9's entries 4..7; 17: past
    # chunk 9's last entry, its last action (what the robot holds)
    np.testing.assert_array_equal(out[:, 0], [10, 605, 606, 904, 905, 906, 907, 907])
    np.testing.assert_array_equal(robot[:, 0], np.arange(10, 18))  # the robot's rows are not changed
    assert plan.prefix(10, 0, robot) is robot  # no chain: the robot's rows are the plan
    assert plan.prefix(10, 6, None) is None
    # a pending query never answered here (superseded, lost) is skipped: its rows stay the older plan's
    out = plan.prefix(10, 7, robot)
    np.testing.assert_array_equal(out[:, 0], [10, 11, 12, 904, 905, 906, 907, 907])


def test_queue_chains_pipelined_queries_and_bounds_them_by_the_newest_pending():
    cq = ChunkQueue(P, 4, inflight=2)
    cq.start(np.arange(P, dtype=float)[:, None], prior=3)
    assert cq.scheduled(4) and not cq.scheduled(3)
    q1 = cq.query(4)
    assert q1.chain == 0 and q1.prefix_len == 4 and cq.can_pipeline
    assert cq.next_query == 4 + cq.effective_horizon()  # due again whether or not q1 is answered
    q2 = cq.query(6)
    assert q2.chain == 4  # it names the oldest unanswered query
    assert q2.prefix_len == 4 + P - 6 and q2.horizon == 2  # counted from the newest pending chunk
    assert not cq.can_pipeline  # two unanswered: full
    rec = cq.arrive(7, 4, 100 + np.arange(P, dtype=float)[:, None])
    assert rec["delay"] == 3 and rec["entry"] == 3 and cq.pending == 1
    rec = cq.arrive(9, 6, 200 + np.arange(P, dtype=float)[:, None])
    assert rec["chain"] == 4 and rec["entry"] == 3
    one = ChunkQueue(P, 4)  # one in flight: no chain, whatever is pending
    one.start(np.zeros((P, 1)), prior=3)
    one.query(4)
    assert not one.can_pipeline and one.query(5).chain == 0
    with pytest.raises(ValueError, match="inflight"):
        ChunkQueue(P, 4, inflight=0)


@pytest.mark.parametrize("delays", [[5] * 20, [4, 5] * 10, [5, 3, 4, 5, 3, 4] * 4])
def test_pipelined_replay_never_starves_where_one_in_flight_must(tmp_path, delays):
    # P = 8, h = 4: consecutive delays summing past 8 empty the chunk with one query in flight;
    # three in flight keep it fed while each delay stays within the recent max (the first is the largest)
    single, _, _ = _replay(tmp_path, delays)
    piped, acts, _ = _replay(tmp_path, delays, inflight=3)
    assert single.starved > 0 and piped.starved == 0, (single.starved, piped.starved)
    assert [q[1] for q in piped.queries[1:]] == [delays[k % len(delays)] for k in range(len(piped.queries) - 1)]
    # every action is an entry of the latest arrived chunk: (a - t) / 99 names its query tick
    src = (acts - np.arange(len(acts))) / 99
    assert np.array_equal(src, np.round(src))


def test_a_chained_prefix_is_what_the_robot_executes_while_it_waits(tmp_path):
    # the point of the chain: the rows the policy holds are the actions the robot commands
    # between the observation and the reply, though some come from chunks it had not received
    delays = [5] * 30
    log, acts, pol = _replay(tmp_path, delays, steps=100, inflight=3)
    assert log.starved == 0
    arrival = {q: q + d for q, d, _ in log.queries}  # query tick -> the tick its reply was used
    chained = 0
    for call in pol.calls[1:]:
        t = int(call["t"][0])
        true = arrival[t] - t
        if t + true > len(acts) or call["prefix"] is None:
            continue
        rows = call["prefix"][0, :true, 0].numpy()
        np.testing.assert_array_equal(rows, acts[t:t + true], err_msg=f"query at tick {t}")
        # rows from a chunk whose reply was not in at tick t: (a - tick) / 99 names its query
        sources = np.round((rows - np.arange(t, t + true)) / 99).astype(int)
        chained += any(arrival.get(int(q), 0) > t for q in sources)
    assert chained > 5  # the equality above held for prefixes the robot could not have built itself
    # the pipelined schedule: a query every <= 3 ticks, though each reply takes 5
    assert max(np.diff([q[0] for q in log.queries[1:]])) <= 3


def test_a_trace_records_and_replays_its_inflight(tmp_path):
    with pytest.raises(TraceError, match="inflight"):
        _trace(tmp_path, [3, 3], inflight=0)
    with pytest.raises(TraceError, match="inflight"):
        _trace(tmp_path, [3, 3], inflight="2")
    assert _trace(tmp_path, [3, 3], inflight=2).estimator["inflight"] == 2
    for bad in (-1, "4", True):
        with pytest.raises(TraceError, match="within"):
            _trace(tmp_path, [3, 3], inflight=2, within=bad)
    # the replay follows a recorded within: past it (delay 5 > 4) one in flight, as recorded
    held, _, _ = _replay(tmp_path, [5] * 20, inflight=2, within=4)
    piped, _, _ = _replay(tmp_path, [5] * 20, inflight=2)
    single, _, _ = _replay(tmp_path, [5] * 20)
    assert held.starved == single.starved > 0 and piped.starved == 0


def test_runner_pipelines_and_chains_in_process():
    from remac_ft.execution.realtime import RealtimeRunner

    robot, pol = TickRobot(), ClockPolicy(16)
    log = RealtimeRunner(robot, _strategy("remac", pol), horizon=4, injected_latency=0.1, inflight=3).run(60)
    assert log.estimator["inflight"] == 3
    assert len(robot.sent) == 60
    chained = [q for q in log.queries if q.get("chain")]
    assert chained  # 0.1 s = 5 ticks > h = 4: the next query went out before the last reply
    for q in chained:
        assert q["chain"] < q["tick"]
    with pytest.raises(ValueError, match="inflight"):
        RealtimeRunner(TickRobot(), _strategy("remac", ClockPolicy(16)), horizon=4, inflight=0)


def test_auto_inflight_pipelines_vlash_and_rtc_and_the_finetunes_within_their_trained_delays():
    from remac_ft.execution.realtime import RealtimeRunner, resolve_inflight, resolve_within
    from remac_ft.policies.runner import PolicyRunner as PR

    assert resolve_inflight("auto", "vlash") == 3
    assert resolve_inflight("auto", "rtc") == 3
    # the prefix-held finetunes: two, within the q_max the handshake names; one when it is unknown
    assert [resolve_inflight("auto", m, 4) for m in ("remac", "ttrtc")] == [2, 2]
    assert [resolve_within("auto", m, 4) for m in ("remac", "ttrtc")] == [4, 4]
    assert [resolve_inflight("auto", m) for m in ("remac", "ttrtc", "naive", "a2c2", "")] == [1] * 5
    assert [resolve_within("auto", m, 4) for m in ("rtc", "vlash", "naive")] == [None] * 3
    assert resolve_within("auto", "remac", 0) is None
    assert resolve_inflight(2, "vlash") == 2 and resolve_within(2, "remac", 4) is None  # an explicit count wins
    for bad in (0, -1, True, 1.5, "3"):
        with pytest.raises(ValueError, match="inflight"):
            resolve_inflight(bad, "remac")
    # the runner's default is auto: remac without a q_max one in flight, with one two within it
    assert RealtimeRunner(TickRobot(), _strategy("remac", ClockPolicy(16)), horizon=4).inflight == 1
    r = RealtimeRunner(TickRobot(), _strategy("remac", ClockPolicy(16)), horizon=4, q_max=4)
    assert (r.inflight, r.within) == (2, 4)
    vl = make_strategy("vlash", vlash=PR(ClockPolicy(16, state_dim=2, action_dim=2), identity_stats(2, 2)))
    assert RealtimeRunner(TickRobot(), vl, horizon=4).inflight == 3


def _queue_run(delays, steps=200, **kw):
    """A ChunkQueue driven tick by tick on a synthetic delay sequence (the k-th query's reply
    arrives delays[k] ticks after it): (starved ticks, query ticks, most unanswered at once)."""
    cq = ChunkQueue(P, 4, **kw)
    cq.start(np.zeros((P, 1)), prior=delays[0])
    due, sent, most = {}, [], 0
    for t in range(steps):
        for q in [q for q, at in due.items() if at == t]:
            del due[q]
            cq.arrive(t, q, np.zeros((P, 1)))
        if cq.scheduled(t) and cq.can_pipeline:
            cq.query(t)
            due[t] = t + delays[len(sent) % len(delays)]
            sent.append(t)
        most = max(most, cq.pending)
        cq.action(t)
    return cq.starved, sent, most


def test_within_pipelines_while_the_delay_is_trained_and_holds_one_past_it():
    # delays 3-4 and a rare 5 on P = 8 (the slow machine's 40 ms): one in flight starves on every
    # 4 followed by a 5; within q_max = 4 (the estimate, p95 of 40, stays 4) two go out, spaced
    # P - recent max: only the first 5, above the recent max, starves (a tick), after it h_eff = 3
    mixed = ([3, 4, 3, 3, 4, 4, 3, 4, 4, 3] * 4)[:-1] + [5]
    one, _, _ = _queue_run(mixed, steps=500)
    starved, sent, most = _queue_run(mixed, steps=500, inflight=2, within=4)
    assert one == 3 and starved == 1 and most == 2, (one, starved)
    assert min(np.diff(sent)) >= 3  # no margin: never the halved interval of 2
    _, sent_max, _ = _queue_run(mixed, steps=500, inflight=2)  # the margin on the max (RTC's, VLASH's rule)
    assert min(np.diff(sent_max)) == 2
    # a delay of 5 every query (past q_max = 4): exactly one in flight's schedule, holds included
    assert _queue_run([5] * 20, inflight=2, within=4) == _queue_run([5] * 20)
    assert _queue_run([5] * 20, inflight=2)[0] == 0  # (unlimited pipelining would not hold)
    with pytest.raises(ValueError, match="within"):
        ChunkQueue(P, 4, inflight=2, within=P)


# ------------------------------------------------------------------------------ over gRPC

grpc = pytest.importorskip("grpc")


def test_server_chains_a_pipelined_robots_prefix_onto_the_chunks_it_sent():
    from remac_ft.checkpoint import weights_fingerprint
    from remac_ft.deploy import policy_pb2 as pb
    from remac_ft.deploy.client import RobotClient
    from remac_ft.deploy.server import PolicyServer, ServedPolicy

    p, dim = 16, 2
    pol = ClockPolicy(p, state_dim=1, action_dim=dim)
    runner = PolicyRunner(pol, identity_stats(1, dim))
    sp = ServedPolicy(make_strategy("remac", runner, runner), "toy:clock(1)", 0.02,
                      weights_fingerprint(pol.state_dict()), max_input_z=None, max_action_z=None)
    srv = PolicyServer(sp, "127.0.0.1", 0, log=lambda m: None)
    srv.servicer.record = True
    spec = pb.RobotSpec(action_dim=dim, state_dim=1, state_layout="toy:clock(1)", control_period_s=0.02)
    c = RobotClient(srv.address, spec, horizon=8, injected_latency=0.2, inflight=3, connect_timeout_s=10.0)
    try:
        log = c.run(TickRobot(), 90, seed=0)
        assert c.inflight == 3 and log.estimator["inflight"] == 3
        got = srv.servicer.received[c.hello.session_id][1:]
    finally:
        c.close()
        srv.stop(None)
    sent = {s["tick"]: s for s in log.sent}
    chained = [r for r in got if sent[r["tick"]]["chain"]]
    assert chained  # 0.2 s = 10 ticks > P - h: queries went out with others unanswered
    rewritten = 0
    for r in chained:
        s = sent[r["tick"]]
        mine, given = s["prefix"].astype(np.float32), r["prefix"]
        # rows the server replaced name a query at or after the chain (the pending chunks it sent);
        # the others are the robot's own
        t = r["tick"]
        for i in range(p):
            if given[i, 0] != mine[i, 0]:
                src = (given[i, 0] - (t + i)) / 99
                assert src >= s["chain"] or given[i, 0] == given[i - 1, 0], (t, i)
                rewritten += 1
    assert rewritten > 0  # (a chain tick that is not earlier, or without a prefix: tests/test_deploy.py)


def test_auto_robot_pipelines_a_served_finetune_within_the_q_max_of_the_handshake():
    from remac_ft.checkpoint import weights_fingerprint
    from remac_ft.deploy import policy_pb2 as pb
    from remac_ft.deploy.client import RobotClient
    from remac_ft.deploy.server import PolicyServer, ServedPolicy

    pol = ClockPolicy(P, state_dim=1, action_dim=2)
    runner = PolicyRunner(pol, identity_stats(1, 2))
    sp = ServedPolicy(make_strategy("remac", runner, runner), "toy:clock(1)", 0.02,
                      weights_fingerprint(pol.state_dict()), q_max=3, max_input_z=None, max_action_z=None)
    srv = PolicyServer(sp, "127.0.0.1", 0, log=lambda m: None)
    spec = pb.RobotSpec(action_dim=2, state_dim=1, state_layout="toy:clock(1)", control_period_s=0.02)
    c = RobotClient(srv.address, spec, horizon=4, injected_latency=0.05, connect_timeout_s=10.0)  # inflight=auto
    try:
        log = c.run(TickRobot(), 30, seed=0)
    finally:
        c.close()
        srv.stop(None)
    assert (c.inflight, c.within) == (2, 3)
    assert log.estimator["inflight"] == 2 and log.estimator["within"] == 3  # recorded: the replay follows it


def test_eval_replays_a_trace_under_another_inflight(tmp_path):
    # `remac-ft eval delay_model=replay trace=FILE eval.replay_inflight=3`: the recorded delays
    # under the pipelined schedule (what the robot would have starved with three in flight)
    from types import SimpleNamespace

    from omegaconf import OmegaConf

    from remac_ft.config.checks import ConfigError, validate
    from remac_ft.config.schema import RecipeConfig
    from remac_ft.execution.evaluate import run_eval
    from remac_ft.seeds import eval_seeds

    seed = eval_seeds(0, 1)[0]
    rec = [{"tick": 0, "used": 0, "delay": 0}] + [{"tick": 0, "used": 0, "delay": 5}] * 10
    est = {"window": 20, "quantile": 0.95, "cold_start": 1, "adaptive": True, "prior": 5, "h": 4}
    (tmp_path / "trace.json").write_text(json.dumps({"episodes": [{"seed": seed, "trace": rec, "estimator": est}]}))
    pol = ClockPolicy(8, state_dim=35, action_dim=14, clock=0.0)
    run = SimpleNamespace(base=(pol, identity_stats(35, 14)), remac=None, q_max=None, data_seeds=[],
                          task={"name": "transfer_cube", "obs": "state", "cameras": ["top"], "image_size": [120, 160]})
    starved = {}
    for inflight, within in ((None, None), (3, None), (3, 4)):  # (3, 4): eval.replay_within=4, delays of 5
        cfg = OmegaConf.structured(RecipeConfig)
        cfg.out, cfg.ckpt = str(tmp_path / f"ev{inflight}_{within}"), "toy"
        cfg.task.episode_len = 40
        e = cfg.eval
        e.methods, e.horizons, e.delay_model, e.trace = ["naive"], [4], "replay", str(tmp_path / "trace.json")
        e.episodes, e.num_envs, e.workers, e.replay_inflight, e.replay_within = 1, 1, 0, inflight, within
        res = run_eval(cfg, run=run)
        assert res["config"]["replay_inflight"] == (inflight or 1) and res["config"]["replay_within"] == within
        starved[inflight, within] = res["cells"][0]["starved"]
    assert starved[None, None] > 0 and starved[3, None] == 0, starved
    assert starved[3, 4] == starved[None, None]  # past the within delay: one in flight's schedule
    cfg = OmegaConf.structured(RecipeConfig)
    cfg.eval.replay_inflight = 2  # without a replay: refused, naming the key
    with pytest.raises(ConfigError, match="replay_inflight"):
        validate(cfg)
    cfg = OmegaConf.structured(RecipeConfig)
    cfg.eval.replay_within = 4
    with pytest.raises(ConfigError, match="replay_within"):
        validate(cfg)
