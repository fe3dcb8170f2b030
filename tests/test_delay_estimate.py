"""The delay estimate, the chunk queue's schedule, and the simulator replaying recorded delays.

Synthetic traces only (no wall clock): the estimator forgets a cold-start spike, takes a
quantile, respects the consumption bound; the replayed executor equals the fixed model on
a constant trace; the adaptive schedule never starves while the delays allow it, and the
fallback (hold, then splice at the arrival tick) is what happens and is counted otherwise.
"""

import json

import numpy as np
import pytest

from remac_ft.execution.estimate import DelayEstimator, WindowMax
from remac_ft.execution.executor import run_episodes
from remac_ft.execution.schedule import ChunkQueue, held_prefix
from remac_ft.execution.strategies import make_strategy
from remac_ft.execution.toy import ClockEnv, ClockPolicy, identity_stats
from remac_ft.execution.traces import TraceError, load_trace
from remac_ft.policies.runner import PolicyRunner


# ------------------------------------------------------------------------------ the estimator

def test_cold_start_spike_is_forgotten():
    est = DelayEstimator(window=5, quantile=0.95, cold_start=1, prior=9)
    assert est.estimate() == 9  # nothing measured: the prior
    est.observe(12)  # the first query: a cold start (JIT, first gRPC call)
    assert est.estimate() == 12  # stands in until a real measurement exists
    for _ in range(3):
        est.observe(3)
    assert est.estimate() == 3  # never in the window
    # RTC's running window max keeps the spike for `window` queries
    wm = WindowMax(5)
    for d in (12, 3, 3, 3):
        wm.observe(d)
    assert wm.estimate() == 12


def test_quantile_of_the_window():
    # the window's own (empirical) quantile, the rule before the prediction bound
    est = DelayEstimator(window=20, quantile=0.95, cold_start=0, rank="empirical")
    for d in [2] * 18 + [5, 9]:
        est.observe(d)
    assert est.estimate() == 5  # p95 of 20 values: the 19th smallest; the one spike (9) is not it
    assert est.upper() == 9  # the schedule still plans for it
    est.observe(9)
    assert est.estimate() == 9  # two large ones in the last 20: now it is
    est = DelayEstimator(window=40, quantile=0.9, cold_start=0, rank="empirical")
    for d in list(range(1, 41)):
        est.observe(d)
    assert est.estimate() == 36  # 0.9 * 40 = 36: the 36th smallest
    est = DelayEstimator(window=4, quantile=0.5, cold_start=0, rank="empirical")
    for d in (10, 10, 10, 10, 1, 1, 1, 2):
        est.observe(d)
    assert est.estimate() == 1  # the window moved past the 10s: median of 1, 1, 1, 2


def test_predictive_rank_of_the_window():
    # the default: of n delays the ceil(q (n + 1))-th smallest (the max while q (n + 1) > n)
    est = DelayEstimator(quantile=0.95, cold_start=0)
    assert est.window == 40 and est.rank == "predictive"
    for d in [2] * 18 + [5, 9]:
        est.observe(d)
    assert est.estimate() == 9  # 20 delays: ceil(0.95 * 21) = 20, the largest
    for d in [2] * 20:
        est.observe(d)
    assert est.estimate() == 5  # 40 delays: ceil(0.95 * 41) = 39, the second largest; one spike is not it
    est = DelayEstimator(window=40, quantile=0.9, cold_start=0)
    for d in list(range(1, 41)):
        est.observe(d)
    assert est.estimate() == 37  # ceil(0.9 * 41) = 37
    est = DelayEstimator(window=9, quantile=0.9, cold_start=0)
    for d in list(range(1, 10)):
        est.observe(d)
    assert est.estimate() == 9  # 0.9 * 10 = 9 exactly (in floating point a hair above): the 9th
    assert DelayEstimator(window=3, rank="predictive").settings()["rank"] == "predictive"


@pytest.mark.parametrize("rank,bound", [("predictive", 0.05), ("empirical", None)])
def test_predictive_rank_is_exceeded_at_most_one_in_twenty(rank, bound):
    # i.i.d. jittery integer delays (a rounded log-normal, as measured round trips look): the
    # next delay exceeds the predictive p95 in <= 5 % of queries; the window's empirical p95
    # (20 delays: the second largest) is exceeded about twice as often
    rng = np.random.default_rng(7)
    delays = np.ceil(np.exp(rng.normal(1.0, 0.45, size=20000))).astype(int)
    est = DelayEstimator(window=40 if rank == "predictive" else 20, quantile=0.95, cold_start=0, rank=rank)
    under = 0
    for k, d in enumerate(delays):
        if k >= 40:
            under += int(d > est.estimate())
        est.observe(int(d))
    rate = under / (len(delays) - 40)
    if bound is not None:
        assert rate <= bound, rate
    else:
        assert rate > 0.06, rate  # the old rule misses the 5 % on the same stream


def test_consumption_bound_and_padded_prefix():
    est = DelayEstimator(cold_start=0)
    est.observe(7)
    assert est.bounded(10) == 7 and est.bounded(3) == 3 and est.bounded(-2) == 0
    chunk = np.arange(8, dtype=np.float32)[:, None] * np.ones((1, 2), dtype=np.float32)
    prefix, plen = held_prefix(chunk, 5)
    assert plen == 3
    np.testing.assert_array_equal(prefix[:3, 0], [5, 6, 7])
    np.testing.assert_array_equal(prefix[3:, 0], 7)  # the last real action, not zeros
    assert held_prefix(chunk, 8) == (None, 0)
    # a query is never told more than the chunk's remaining entries
    q = ChunkQueue(8, 4, DelayEstimator(cold_start=0, prior=7), adaptive=False)
    q.start(chunk)
    query = q.query(6)
    assert query.estimate_raw == 7 and query.estimate == 2 and query.prefix_len == 2


@pytest.mark.parametrize("bad", [{"window": 0}, {"quantile": 0.0}, {"quantile": 1.5}, {"cold_start": -1},
                                 {"rank": "median"}])
def test_bad_estimator_settings_are_refused(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        DelayEstimator(**bad)


# ------------------------------------------------------------------------------ replay

P = 8


def _strategy(name, pol):
    r = PolicyRunner(pol, identity_stats(1, pol.action_dim))
    return make_strategy(name, r, r)


def _trace_file(tmp_path, episodes, **settings):
    """A file as `remac-ft robot out=` writes it: per episode its seed, estimator and trace."""
    eps = []
    for seed, delays, prior in episodes:
        rec = [{"tick": 0, "used": 0, "delay": 0}] + [{"tick": 0, "used": 0, "delay": d} for d in delays]
        eps.append({"seed": seed, "trace": rec,
                    "estimator": {"window": 20, "quantile": 0.95, "cold_start": 1, "adaptive": True,
                                  "prior": prior, **settings}})
    path = tmp_path / "trace.json"
    path.write_text(json.dumps({"episodes": eps}))
    return load_trace(path)


@pytest.mark.parametrize("method", ["naive", "remac", "rtc"])
@pytest.mark.parametrize("d,h,margin", [(0, 4, 1), (2, 4, 1), (3, 4, 1), (2, 5, 1), (4, 4, 0), (3, 5, 0)])
def test_replay_of_a_constant_trace_is_the_fixed_model(tmp_path, method, d, h, margin):
    seeds = [11, 12]
    trace = _trace_file(tmp_path, [(s, [d] * 5, d) for s in seeds], margin=margin)
    out = {}
    for model in ("fixed", "replay"):
        env, pol = ClockEnv(), ClockPolicy(P)
        logs = run_episodes(env, _strategy(method, pol), seeds, horizon=h, delay=d, episode_len=40,
                            delay_model=model, trace=trace if model == "replay" else None)
        out[model] = (env.actions, [log.queries for log in logs], [log.chunk_ids for log in logs],
                      [(c["delay"], None if c["prefix"] is None else c["prefix"].numpy()) for c in pol.calls])
    np.testing.assert_array_equal(out["fixed"][0], out["replay"][0])
    assert out["fixed"][1] == out["replay"][1] and out["fixed"][2] == out["replay"][2]
    for (df, pf), (dr, pr) in zip(out["fixed"][3], out["replay"][3]):
        assert df == dr and (pf is None) == (pr is None)
        if pf is not None:
            np.testing.assert_array_equal(pf, pr)


def _replay(tmp_path, delays, h, adaptive=True, steps=120, method="remac", margin=1):
    trace = _trace_file(tmp_path, [(1, delays, delays[0])], adaptive=adaptive, margin=margin)
    env, pol = ClockEnv(), ClockPolicy(P)
    log = run_episodes(env, _strategy(method, pol), [1], horizon=h, delay=0, episode_len=steps,
                       delay_model="replay", trace=trace)[0]
    return log, env.actions[:, 0, 0]


@pytest.mark.parametrize("rank", [None, "empirical", "predictive"])
def test_replay_estimates_with_the_rank_the_trace_recorded(tmp_path, rank):
    # the replayed robot is told what the recorded robot's estimator told it: the trace's rank,
    # and the window's own quantile for a trace recorded before the predictive rank existed
    delays = [3] + [2] * 18 + [4, 3] + [2] * 20
    settings = {} if rank is None else {"rank": rank}
    trace = _trace_file(tmp_path, [(1, delays, 3)], **settings)
    env, pol = ClockEnv(), ClockPolicy(P)
    log = run_episodes(env, _strategy("remac", pol), [1], horizon=4, delay=0, episode_len=170,
                       delay_model="replay", trace=trace)[0]
    est = DelayEstimator(window=20, quantile=0.95, cold_start=1, prior=3, rank=rank or "empirical")
    want = []
    for k in range(len(log.queries) - 1):  # a trace shorter than the episode repeats
        want.append(est.estimate())
        est.observe(delays[k % len(delays)])
    got = [q[2] for q in log.queries[1:]]
    assert got == want
    # after the two late ones (4, 3) the predictive p95 of 20 is their max (4), the empirical the 19th smallest (3)
    assert got[21] == (4 if rank == "predictive" else 3)


def test_estimator_state_round_trips():
    est = DelayEstimator(window=5, cold_start=1)
    for d in (9, 2, 3, 4, 2, 3, 6):
        est.observe(d)
    again = DelayEstimator(window=5, cold_start=1).load(json.loads(json.dumps(est.state())))
    assert again.state() == est.state()
    assert (again.estimate(), again.upper()) == (est.estimate(), est.upper())
    for d in (1, 1, 1):
        est.observe(d)
        again.observe(d)
        assert (again.estimate(), again.upper()) == (est.estimate(), est.upper())
    fresh = DelayEstimator(window=5, cold_start=1)
    fresh.observe(9)
    assert fresh.estimate() == 9  # a fresh one takes the first delay as its cold start
    carried = DelayEstimator(window=5, cold_start=1).load(est.state())
    carried.observe(9)
    assert carried.estimate() == 9 and carried.history[-1] == 9  # a carried one does not: it is measured


def test_replay_starts_each_episode_from_the_carried_state(tmp_path):
    # the robot's second episode started from the delays its first measured (carry=true):
    # the replay's estimates start there, not from the prior
    delays = [2] * 10
    trace = _trace_file(tmp_path, [(1, delays, 2)], window=40, rank="predictive",
                        carried={"history": [6] * 30, "recent": [6] * 30, "seen": 31, "latest": 6})
    assert trace.episodes[0].carried["seen"] == 31
    env, pol = ClockEnv(), ClockPolicy(P)
    log = run_episodes(env, _strategy("remac", pol), [1], horizon=4, delay=0, episode_len=30,
                       delay_model="replay", trace=trace)[0]
    assert [q[2] for q in log.queries[1:4]] == [6, 6, 6]  # 30 sixes in the window: p95 is 6
    plain = _trace_file(tmp_path, [(1, delays, 2)], window=40, rank="predictive")
    log = run_episodes(ClockEnv(), _strategy("remac", ClockPolicy(P)), [1], horizon=4, delay=0, episode_len=30,
                       delay_model="replay", trace=plain)[0]
    assert [q[2] for q in log.queries[1:4]] == [2, 2, 2]
    for bad in ({"history": [-1]}, {"history": "3"}, {"seen": "x"}, {"latest": -2}):
        with pytest.raises(TraceError, match="carried"):
            _trace_file(tmp_path, [(1, delays, 2)], carried=bad)


def test_schedule_never_starves_on_delays_up_to_half_the_chunk(tmp_path):
    # h <= P / 2: every query goes out by entry P / 2, so no delay <= P / 2 can starve the
    # robot, estimate right or wrong (the estimator under-estimates some of these jitters)
    rng = np.random.default_rng(0)
    under = 0
    for _ in range(5):
        delays = [int(v) for v in rng.integers(0, P // 2 + 1, size=30)]
        log, _ = _replay(tmp_path, delays, h=P // 2)
        assert log.starved == 0, delays
        assert [q[1] for q in log.queries[1:]] == [delays[k % 30] for k in range(len(log.queries) - 1)]
        under += log.underestimates
    assert under > 0  # the property does not rest on the estimate being right


def test_adaptive_schedule_shortens_h_when_d_plus_h_exceeds_p(tmp_path):
    # h = 6, P = 8: the every-h schedule runs out whenever d > 2; the adaptive one queries at
    # P - (recent max) and never does, on a constant trace and on one whose delay drifts up
    for delays in ([4] * 20, [2] * 5 + [3] * 5 + [4] * 10, [3, 4, 2, 4, 3] * 4):
        log, _ = _replay(tmp_path, delays, h=6)
        fixed, _ = _replay(tmp_path, delays, h=6, adaptive=False)
        assert log.starved == 0 and fixed.starved > 0, (delays, log.starved, fixed.starved)
        gaps = np.diff([q[0] for q in log.queries[1:]])
        assert gaps.min() < 6  # it did shorten h


def test_a_delay_beyond_the_chunk_holds_then_splices_at_the_arrival_tick(tmp_path):
    # d = 6 with P = 8: the one-in-flight loop cannot keep up (6 + 6 > 8); it holds the last
    # action and continues the new chunk at the entry after the last one it executed
    log, acts = _replay(tmp_path, [6], h=4, steps=60, method="naive")
    assert log.starved > 0
    ids = np.asarray(log.chunk_ids)
    held = {t for t in range(1, 60) if acts[t] == acts[t - 1]}
    assert len(held) == log.starved  # every held tick is a counted starved tick, and nothing else repeats
    splices = 0
    for t in range(1, 60):
        if ids[t] != ids[t - 1]:
            # ClockPolicy: entry j of the chunk queried at tick q is 100 q + j; the splice entry is
            # the number of actions the robot executed (did not hold) since the observation
            q = int(acts[t] // 100)
            executed = sum(1 for k in range(q, t) if k not in held)
            assert acts[t] - 100 * q == executed, (t, q)
            splices += 1
    assert splices >= 4


def test_replay_refuses_what_it_cannot_run(tmp_path):
    trace = _trace_file(tmp_path, [(1, [2], 2)])
    for name in ("sync", "te"):
        with pytest.raises(ValueError, match="latest-chunk"):
            run_episodes(ClockEnv(), _strategy(name, ClockPolicy(P)), [1], horizon=4, delay=0, episode_len=5,
                         delay_model="replay", trace=trace)
    with pytest.raises(ValueError, match="needs a trace"):
        run_episodes(ClockEnv(), _strategy("naive", ClockPolicy(P)), [1], horizon=4, delay=0, episode_len=5,
                     delay_model="replay")


def test_bad_trace_files_name_the_problem(tmp_path):
    with pytest.raises(TraceError, match="no such file"):
        load_trace(tmp_path / "missing.json")
    (tmp_path / "a.json").write_text("{not json")
    with pytest.raises(TraceError, match="not JSON"):
        load_trace(tmp_path / "a.json")
    (tmp_path / "b.json").write_text(json.dumps({"episodes": [{"seed": 1, "measured_delays": [2]}]}))
    with pytest.raises(TraceError, match="per-query 'trace'"):
        load_trace(tmp_path / "b.json")


def test_eval_replays_a_trace_beyond_the_fixed_limit(tmp_path):
    # `remac-ft eval delay_model=replay trace=FILE` on the real ALOHA env, with delays the
    # fixed model refuses (d = 6 > P - h = 4): the cell runs, its starved ticks are counted
    from types import SimpleNamespace

    from omegaconf import OmegaConf

    from remac_ft.config.schema import RecipeConfig
    from remac_ft.execution.evaluate import run_eval
    from remac_ft.seeds import eval_seeds

    seeds = eval_seeds(0, 2)
    _trace_file(tmp_path, [(seeds[0], [2, 6, 6], 2), (seeds[1], [3, 3], 3)])  # median 3
    pol = ClockPolicy(8, state_dim=35, action_dim=14, clock=0.0)
    run = SimpleNamespace(base=(pol, identity_stats(35, 14)), remac=None, q_max=None, data_seeds=[],
                          task={"name": "transfer_cube", "obs": "state", "cameras": ["top"], "image_size": [120, 160]})
    cfg = OmegaConf.structured(RecipeConfig)
    cfg.out, cfg.ckpt = str(tmp_path / "ev"), "toy"
    cfg.task.episode_len = 30
    e = cfg.eval
    e.methods, e.horizons, e.delay_model, e.trace = ["naive"], [4], "replay", str(tmp_path / "trace.json")
    e.episodes, e.num_envs, e.workers = 2, 2, 0
    res = run_eval(cfg, run=run)
    (cell,) = res["cells"]
    assert cell["delay"] == 3 and cell["horizon"] == 4 and res["config"]["trace"] == e.trace
    assert cell["starved"] > 0 and cell["queries"] > 0
    eps = [json.loads(line) for line in (tmp_path / "ev" / "episodes.jsonl").read_text().splitlines()]
    assert eps[0]["delays_true"][:3] == [2, 6, 6] and set(eps[1]["delays_true"]) == {3}
    assert eps[1]["starved"] == 0 and eps[0]["starved"] > 0


def test_sim_robot_meets_the_executors_execution_noise():
    # `remac-ft robot action_noise_std=X` and the replaying simulator draw the same noise,
    # tick for tick, for the same seed (the two paths then differ only in their delays)
    from remac_ft.execution.realtime import SimRobot

    class Recorder:  # an AlohaEnv stand-in: records what it is stepped with
        obs_mode = "state"

        def reset(self, seed):
            self.stepped = []
            return {"qpos": np.zeros(14), "qvel": np.zeros(14), "env_state": np.zeros(7)}, {}

        def step(self, a):
            self.stepped.append(np.array(a))
            return {}, 0.0, False, False, {}

    seed, std = 2_000_000_007, 0.05
    env, pol = ClockEnv(), ClockPolicy(P, clock=0.0)
    run_episodes(env, _strategy("naive", pol), [seed], horizon=4, delay=2, episode_len=12, action_noise_std=std)
    rec = Recorder()
    robot = SimRobot(rec, seed, action_noise_std=std)
    for _ in range(12):
        robot.send_action(np.zeros(2))
    np.testing.assert_allclose(np.stack(rec.stepped), env.actions[:, 0], atol=1e-12)
    assert np.abs(env.actions).max() > 0  # there was noise to compare
