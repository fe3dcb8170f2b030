"""benchmarks/deploy_replay.py: which methods a run can serve, and how an A2C2 method is split
between `serve` (the chunks of the method its head corrects) and `robot` (the head)."""

import json
from pathlib import Path

import pytest
from conftest import load_benchmark


@pytest.fixture(scope="module")
def dr():
    return load_benchmark("deploy_replay")


def _policy(run: Path, role: str, kind: str | None = None) -> None:
    (run / role).mkdir(parents=True)
    (run / role / "config.json").write_text(json.dumps({"kind": kind} if kind else {}))


def test_a2c2_is_served_as_the_method_its_head_corrects(dr):
    assert dr.served_method("a2c2") == ("naive", ["method=a2c2"])
    assert dr.served_method("remac+a2c2") == ("remac", ["method=remac+a2c2"])
    assert dr.served_method("ttrtc+a2c2") == ("ttrtc", ["method=ttrtc+a2c2"])
    assert dr.served_method("rtc") == ("rtc", [])


def test_has_policy_needs_the_head_for_an_a2c2_method(dr, tmp_path):
    run = tmp_path / "run"
    _policy(run, "base")
    assert dr.has_policy(str(run), "naive") is None
    assert "no remac policy" in dr.has_policy(str(run), "remac")
    why = dr.has_policy(str(run), "a2c2")
    assert why is not None and "remac.method=a2c2" in why
    _policy(run, "a2c2/base", kind="a2c2")
    assert dr.has_policy(str(run), "a2c2") is None
    _policy(run, "remac")
    why = dr.has_policy(str(run), "remac+a2c2")  # the head on the base does not correct REMAC's chunks
    assert why is not None and "a2c2.on=remac" in why
    assert "not in this checkout" in dr.has_policy(str(run), "no_such_method")


def test_sign_test_exact_values(dr):
    assert dr.sign_test(0, 0) == 1.0
    assert dr.sign_test(5, 0) == pytest.approx(2 / 32)
    assert dr.sign_test(14, 4) == pytest.approx(2 * 4048 / 2 ** 18)  # sum_{k<=4} C(18, k) = 4048
    assert dr.sign_test(3, 3) == 1.0


def test_paired_counts_discordant_episodes_by_seed(dr, tmp_path):
    real = [{"seed": s, "success": ok} for s, ok in [(1, True), (2, True), (3, False), (4, False), (9, True)]]
    sim = [{"seed": s, "success": ok} for s, ok in [(4, True), (3, False), (2, False), (1, True)]]  # no seed 9
    f = tmp_path / "episodes.jsonl"
    f.write_text("".join(json.dumps(e) + "\n" for e in sim))
    got = dr.paired(real, f)
    assert got == {"pairs": 4, "real_only": 1, "replay_only": 1, "p_sign": 1.0}
    assert dr.paired(real, tmp_path / "missing.jsonl") is None


def _eval_out(d: Path, outcomes: dict[int, bool], starved: int) -> Path:
    d.mkdir()
    rate = sum(outcomes.values()) / len(outcomes)
    (d / "results.json").write_text(json.dumps({"cells": [
        {"method": "rtc", "success_rate": rate, "success_ci": [rate - 0.1, rate + 0.1], "starved": starved}]}))
    (d / "episodes.jsonl").write_text("".join(json.dumps({"seed": s, "success": ok}) + "\n" for s, ok in outcomes.items()))
    return d


def test_compare_pairs_two_replays_episode_by_episode(dr, tmp_path):
    a = _eval_out(tmp_path / "one", {0: True, 1: True, 2: False, 3: False}, starved=32)
    b = _eval_out(tmp_path / "three", {0: True, 1: False, 2: True, 3: True}, starved=1)
    out = dr.compare(a, b)
    assert "one: 0.50" in out and "32 starved" in out and "three: 0.75" in out and "1 starved" in out
    assert "paired over 4 episodes: 1 : 2 (p 1.00)" in out
    with pytest.raises(SystemExit, match="not a `remac-ft eval` output"):
        dr.compare(a, tmp_path)
    c = _eval_out(tmp_path / "other_seeds", {7: True}, starved=0)
    with pytest.raises(SystemExit, match="share no episode seeds"):
        dr.compare(a, c)


def test_markdown_puts_each_robot_cell_beside_its_own_replay(dr):
    def row(variant, method, inj, success, starved, **kw):
        return {"variant": variant, "method": method, "injected_ms": inj, "success": success, "ci_low": success - 0.1,
                "ci_high": success + 0.05, "starved": starved, "d": 5, **kw}
    real = dict(underestimates=3, queries=300, latency_ms_p50=90.4, compute_ms_p50=12.6)
    res = {"rows": [row("dyn: serve+robot", "naive", 75.0, 0.38, 3981, **real, d_range=[5, 6],
                        paired_with_replay={"real_only": 14, "replay_only": 6, "p_sign": 0.116}),
                    row("dyn: serve+robot", "remac", 75.0, 0.88, 3905, **real),
                    row("dyn: serve+robot", "naive", 0.0, 0.96, 0, **real),  # listed before naive's 75 ms
                    row("dyn: simulator replaying the traces", "remac", 75.0, 0.90, 3904),
                    row("dyn: simulator replaying the traces", "naive", 75.0, 0.22, 3980),
                    row("tc: simulator replaying the traces", "naive", 75.0, 0.99, 1)],
           "paired": [{"variant": "dyn", "cells": 2, "real_only": 14, "replay_only": 6, "p_sign": 0.116}]}
    lines = dr.markdown(res).splitlines()
    assert lines[2].startswith("| naive | 0 ms |")
    del lines[2]
    assert lines[2] == ("| naive | 75 ms | 5 (5-6) | 90 ms (13) | 3981 / 3980 | 1.0 % | 0.38 [0.28, 0.43] | "
                        "0.22 [0.12, 0.27] | 14 : 6 (0.12) |")
    assert lines[3].startswith("| remac | 75 ms |") and "3905 / 3904" in lines[3] and lines[3].endswith("|  |")
    assert lines[-1].startswith("dyn: over 2 cells, 14 episodes succeed on the robot only")


def test_serve_keys_become_the_replays_eval_keys(dr):
    # the simulator replaying a trace must run the method the server ran (a gated VLASH)
    assert dr.serve_as_eval(["vlash_from=2", "num_steps=5"]) == ["eval.vlash_from=2", "sampling.num_steps=5"]
    with pytest.raises(SystemExit, match="only vlash_from"):
        dr.serve_as_eval(["max_sessions=2"])
