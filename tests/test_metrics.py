"""Evaluation metrics: Wilson interval, returns, steps to success, smoothness, per-d means."""

import numpy as np
import pytest

from remac_ft.execution.executor import EpisodeLog
from remac_ft.execution.metrics import aggregate, episode_metrics, mean_over_horizons, smoothness, wilson_interval


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.7225, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_smoothness_separates_switches_and_jerk():
    a = np.array([[0.0], [1.0], [2.0], [10.0], [11.0], [12.0]])
    ids = [0, 0, 0, 1, 1, 1]
    s = smoothness(a, ids)
    assert s["switch_change"] == pytest.approx(8.0)
    assert s["within_change"] == pytest.approx(1.0)
    # third differences: a3-3a2+3a1-a0 = 10-6+3-0 = 7; 11-30+6-1 = -14; 12-33+30-2 = 7
    assert s["jerk"] == pytest.approx((7 + 14 + 7) / 3)
    lin = smoothness(np.arange(10.0)[:, None] * [1.0, 2.0], [0] * 10)
    assert lin["jerk"] == pytest.approx(0.0) and lin["switch_change"] is None
    assert lin["within_change"] == pytest.approx(1.5)


def _log(rewards, seed=0, queries=((0, 0, 0), (4, 2, 3))):
    return EpisodeLog(seed, actions=[np.zeros(2)] * len(rewards), chunk_ids=[0] * len(rewards),
                      rewards=list(rewards), queries=list(queries))


def test_episode_and_cell_metrics():
    ok = episode_metrics(_log([0, 1, 2, 4, 4, 4], seed=3))
    assert ok["success"] and ok["return"] == 15 and ok["steps_to_success"] == 4 and ok["steps"] == 6
    assert ok["delays_true"] == [2] and ok["delays_est"] == [3]  # the first query has no delay
    bad = episode_metrics(_log([0, 1, 3, 3]))
    assert not bad["success"] and bad["steps_to_success"] is None
    cell = aggregate([ok, bad])
    assert cell["success_rate"] == 0.5 and cell["successes"] == 1 and cell["episodes"] == 2
    assert cell["mean_return"] == pytest.approx((15 + 7) / 2)
    assert cell["steps_to_success"] == 4  # over successful episodes only
    assert cell["success_ci"] == pytest.approx(list(wilson_interval(1, 2)))
    assert cell["mean_true_delay"] == 2 and cell["mean_est_delay"] == 3


def test_mean_over_horizons_pools_success():
    a = aggregate([episode_metrics(_log([4])), episode_metrics(_log([0]))])
    b = aggregate([episode_metrics(_log([0])), episode_metrics(_log([0]))])
    m = mean_over_horizons([a, b])
    assert m["success_rate"] == 0.25 and m["episodes"] == 4
    assert m["success_ci"] == pytest.approx(list(wilson_interval(1, 4)))
    assert m["mean_return"] == pytest.approx((2 + 0) / 2)


def test_mean_over_horizons_takes_results_file_rows():
    """Rows of benchmarks/results/*.json carry a ``success`` rate and ``episodes``."""
    rows = [{"task": "transfer_cube", "method": "naive", "d": 2, "h": 2, "success": 0.41, "episodes": 100,
             "switch_change": 0.04},
            {"task": "transfer_cube", "method": "naive", "d": 2, "h": 3, "success": 0.93, "episodes": 100}]
    m = mean_over_horizons(rows)
    assert m["successes"] == 134 and m["episodes"] == 200 and m["success_rate"] == pytest.approx(0.67)
    assert m["success_ci"] == pytest.approx(list(wilson_interval(134, 200)))
    assert m["switch_change"] == pytest.approx(0.04) and m["mean_return"] is None
    with pytest.raises(ValueError, match="per-h rows"):
        mean_over_horizons(rows + [{"d": 2, "h": "mean", "success": 0.67, "episodes": 200}])
    with pytest.raises(ValueError, match="'success' and 'episodes'"):
        mean_over_horizons([{"d": 2, "h": 2, "episodes": 100}])


# ---------------------------------------------------------------- run_eval end to end

import json  # noqa: E402
from types import SimpleNamespace  # noqa: E402

from omegaconf import OmegaConf  # noqa: E402

from remac_ft.config.schema import RecipeConfig  # noqa: E402
from remac_ft.execution.evaluate import run_eval  # noqa: E402
from remac_ft.execution.strategies import MissingPolicy  # noqa: E402
from remac_ft.execution.toy import ClockPolicy, identity_stats  # noqa: E402
from remac_ft.seeds import eval_seeds  # noqa: E402

TASK = {"name": "transfer_cube", "obs": "state", "cameras": ["top"], "image_size": [120, 160], "episode_len": 400}


def _run(deterministic=False, remac=True, data_seeds=()):
    kw = {"methods": ("none", "hold")} if deterministic else {"noise": 0.01}
    pol = ClockPolicy(8, state_dim=35, action_dim=14, clock=0.0, **kw)
    entry = (pol, identity_stats(35, 14))
    return SimpleNamespace(base=entry, remac=entry if remac else None, q_max=1, task=dict(TASK),
                           data_seeds=list(data_seeds))


def _cfg(tmp_path, methods):
    cfg = OmegaConf.structured(RecipeConfig)
    cfg.out = str(tmp_path / "ev")
    cfg.ckpt = "toy"
    cfg.task.episode_len = 8
    cfg.sampling.num_steps = 2
    e = cfg.eval
    e.methods, e.delays, e.horizons = methods, [0, 2], [2, 7]
    e.episodes, e.num_envs, e.workers, e.bid_samples = 3, 2, 0, 2
    return cfg


def test_run_eval_writes_tables_and_lists_skips(tmp_path):
    methods = ["sync", "naive", "te", "bid", "rtc", "remac", "remac+rtc", "remac+bid"]
    with pytest.warns(UserWarning, match="q_max=1"):
        res = run_eval(_cfg(tmp_path, methods), run=_run())
    out = tmp_path / "ev"
    assert {p.name for p in out.iterdir()} == {"results.json", "results.md", "results.png", "episodes.jsonl"}
    saved = json.loads((out / "results.json").read_text())
    assert saved["cells"] == res["cells"]
    # (0, 2), (0, 7), (2, 2) run; (2, 7) is listed as skipped with the violated rule
    assert {(c["method"], c["delay"], c["horizon"]) for c in res["cells"]} == {
        (m, d, h) for m in methods for d, h in [(0, 2), (0, 7), (2, 2)]}
    assert [(s["delay"], s["horizon"]) for s in res["skipped"]] == [(2, 7)]
    assert "h + d > P" in res["skipped"][0]["reason"]
    assert all(c["episodes"] == 3 for c in res["cells"])
    d0 = next(r for r in res["by_delay"] if r["method"] == "naive" and r["delay"] == 0)
    assert d0["horizons"] == [2, 7] and d0["episodes"] == 6
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == len(res["cells"]) * 3
    ep = json.loads(lines[-1])
    assert ep["steps"] == 8 and len(ep["delays_true"]) == len(range(0, 8, ep["horizon"])) - 1
    assert ep["seed"] in eval_seeds(0, 3)
    md = (out / "results.md").read_text()
    assert "## success rate" in md and "### d = 0" in md and "d=2, h=7" in md and "| remac+bid |" in md
    assert (out / "results.png").read_bytes()[:4] == b"\x89PNG"


def test_run_eval_not_applicable_and_refusals(tmp_path):
    with pytest.warns(UserWarning, match="not applicable"):
        res = run_eval(_cfg(tmp_path, ["naive", "bid", "rtc"]), run=_run(deterministic=True))
    assert set(res["not_applicable"]) == {"bid", "rtc"} and "deterministic" in res["not_applicable"]["bid"]
    assert {c["method"] for c in res["cells"]} == {"naive"}
    assert "## not applicable" in (tmp_path / "ev" / "results.md").read_text()
    with pytest.raises(MissingPolicy, match="remac-ft fit"):
        run_eval(_cfg(tmp_path, ["naive", "remac"]), run=_run(remac=False))
    with pytest.raises(ValueError, match="demonstrations"):
        run_eval(_cfg(tmp_path, ["naive"]), run=_run(data_seeds=eval_seeds(0, 2)))


def test_output_dir_rule(tmp_path):
    from remac_ft.execution.evaluate import _out_dir

    run = tmp_path / "runA"
    (run / "base").mkdir(parents=True)
    cfg = OmegaConf.structured(RecipeConfig)
    cfg.run_dir = str(tmp_path / "runs" / "recipe_name")
    assert _out_dir(cfg, str(run)) == run / "eval"  # beside the evaluated run
    assert _out_dir(cfg, str(run / "base")) == tmp_path / "runs" / "recipe_name" / "eval"
    cfg.out = str(tmp_path / "elsewhere")
    assert _out_dir(cfg, str(run)) == tmp_path / "elsewhere"
