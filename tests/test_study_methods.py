"""The study engine's finetunes follow ``remac.method`` / ``remac.a2c2`` (remac_ft.remac.plan),
as ``remac-ft fit`` does: peers.yaml's finetune jobs each wait for the directory their method
writes (RUN/a2c2/base, RUN/vlash, and for a stack both the finetune and its head), and a tiny
study (smoke sizes) trains an A2C2 head and a REMAC + head stack through the engine, evaluates
them, and after the head alone is deleted retrains the head and not the finetune."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from remac_ft.studies import cells as C, engine, graph as G, spec as S
from study_helpers import TINY_HEAD, InProcess

ROOT = Path(__file__).resolve().parents[1]


def _touch(d: Path) -> None:
    d.mkdir(parents=True, exist_ok=True)
    (d / "config.json").write_text("{}")


def test_peers_finetune_jobs_wait_for_what_their_method_writes(tmp_path):
    spec = S.load("peers", ROOT)
    jobs = {j.key: j for j in G.all_jobs(spec) if j.kind == "finetune"}
    want = {"a2c2": ["a2c2/base"], "vlash": ["vlash"], "vlash_delta": ["vlash"], "best_a2c2": ["remac", "a2c2/remac"],
            "ttrtc_a2c2": ["ttrtc", "a2c2/ttrtc"], "ttrtc_vlash": ["ttrtc"], "best_anneal": ["remac"],
            "official": ["remac"], "paper": ["remac"], "ttrtc": ["ttrtc"]}  # flow_select's candidates
    seen = set()
    for key, job in jobs.items():
        p = G.command_args(spec, tmp_path, job)
        assert p["kind"] == "finetune" and set(spec.finetunes[job.finetune]) <= set(p["args"])
        run = Path(p["run"])
        outs = C.finetune_outputs(C.job_config(tuple(p["args"])), run)
        assert [o.relative_to(run).as_posix() for o in outs] == want[job.finetune], key
        seen.add(job.finetune)
        assert not C.is_done(spec, tmp_path, job)
        _touch(run / "remac" if job.finetune == "a2c2" else run / "a2c2" / "base")  # another method's output
        for o in outs[:-1]:  # a stack's finetune without its head is not done
            _touch(o)
            assert not C.is_done(spec, tmp_path, job), key
        _touch(outs[-1])
        assert C.is_done(spec, tmp_path, job), key
    assert seen == set(want)
    # every peers evaluation now waits on nothing but itself: the finetunes count as done
    todo, done = engine.needed(spec, tmp_path, G.all_jobs(spec))
    assert set(jobs) <= done


TINY = "note: the engine's A2C2 finetunes (smoke sizes)\n" + TINY_HEAD.replace("EXTRA", ", a2c2.train.max_steps=3, a2c2.train.val_every=3") + """\
finetunes:
  a2c2: [remac.method=a2c2]
  lora_a2c2: [remac.prefix_mask=false, remac.curriculum=false, remac.delta_loss=false, remac.a2c2=true]
stages:
  main:
    setup: flow
    seeds: [0]
    eval_seed: test
    cells: [[0, 4]]
    rows:
      - {{method: a2c2, harness: a2c2, finetune: a2c2, delays: [0]}}
      - {{method: "remac+a2c2", harness: "remac+a2c2", finetune: lora_a2c2, delays: [0]}}
"""


def test_the_engine_trains_a2c2_heads_and_a_stack(tc_demos, tmp_path):
    from remac_ft.a2c2.store import is_head_dir

    (tmp_path / "studies").mkdir()
    (tmp_path / "studies" / "tiny.yaml").write_text(TINY.format(data=tc_demos))
    spec = S.load("tiny", tmp_path)
    out = engine.run(spec, tmp_path, InProcess(), log=lambda *_: None, poll_s=0.01)
    assert out.failed == {}
    assert sorted(out.ran) == ["base_b0", "flow_a2c2_s0", "flow_lora_a2c2_s0", "main_a2c2_s0_d0",
                               "main_remac_a2c2_s0_d0"]
    ft = tmp_path / "runs" / "study" / "flow"
    assert is_head_dir(ft / "a2c2_s0" / "a2c2" / "base") and not (ft / "a2c2_s0" / "remac").exists()
    assert (ft / "lora_a2c2_s0" / "remac" / "config.json").exists() and is_head_dir(ft / "lora_a2c2_s0" / "a2c2" / "remac")
    cells = {c["method"]: c for f in tmp_path.glob("runs/study/flow/*/eval_tiny/*/results.json")
             for c in json.loads(f.read_text())["cells"]}
    assert set(cells) == {"a2c2", "remac+a2c2"} and all(c["episodes"] == 1 for c in cells.values())
    # the stack's head lost (an interrupted job): only the head is trained again, not the finetune
    adapter = (ft / "lora_a2c2_s0" / "remac" / "config.json").stat().st_mtime_ns
    shutil.rmtree(ft / "lora_a2c2_s0" / "a2c2" / "remac")
    shutil.rmtree(ft / "lora_a2c2_s0" / "eval_tiny")
    again = engine.run(spec, tmp_path, InProcess(), log=lambda *_: None, poll_s=0.01)
    assert again.failed == {} and sorted(again.ran) == ["flow_lora_a2c2_s0", "main_remac_a2c2_s0_d0"]
    assert is_head_dir(ft / "lora_a2c2_s0" / "a2c2" / "remac")
    assert (ft / "lora_a2c2_s0" / "remac" / "config.json").stat().st_mtime_ns == adapter


def test_a_row_matches_only_evaluations_run_with_its_strategy_keys():
    """A gated VLASH row (eval.vlash_from=2) must not take the plain VLASH row's cells, nor the
    plain row the gated one's: both evaluate the harness method ``vlash`` in the same run."""
    spec = S.load("peers", ROOT)
    rows = {r.method: r for st in spec.stages.values() for r in st.rows}
    plain, gated = rows["vlash"], rows["vlash_gated"]
    old = {"init": "prefix"}  # an evaluation from before the key was recorded: the default, 0
    assert C._strategy_match(plain, old) and not C._strategy_match(gated, old)
    assert C._strategy_match(gated, {"vlash_from": 2}) and not C._strategy_match(plain, {"vlash_from": 2})
