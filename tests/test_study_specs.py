"""Every committed spec (studies/*.yaml) parses, and every one of its jobs' arguments loads as
the config its command reads (a key that does not exist, a bad value or a method the harness
lacks is a failure here, before a study runs for days); a base on a Kinetix pipeline trains
on that pipeline's level. kinetix_scale (issue 27) lists its whole pipeline per level."""

from __future__ import annotations

from pathlib import Path

from remac_ft.config.loader import load_config
from remac_ft.studies import cells as C, graph as G, spec as S

ROOT = Path(__file__).resolve().parents[1]
COMMAND = {"expert": "fit", "demos": "fit", "base": "pretrain", "finetune": "fit", "eval": "eval", "link": None}
#: the keys that differ between the evaluations of one row (checked once a row)
CELL_KEYS = ("delays=", "horizons=", "out=", "ckpt=")


def test_every_spec_parses_and_every_jobs_args_load_as_a_config(tmp_path):
    names = S.available(ROOT)
    assert {"peers", "kinetix_scale", "official_ablation"} <= set(names)
    checked = 0
    for name in names:
        spec = S.load(name, ROOT)
        seen = set()
        for job in G.all_jobs(spec):
            p = G.command_args(spec, tmp_path, job)
            args = tuple(a for a in p["args"] if not (job.kind == "eval" and a.startswith(CELL_KEYS)))
            if p["kind"] == "link" or (p["kind"], args) in seen:
                continue
            seen.add((p["kind"], args))
            load_config(list(p["args"]), command=COMMAND[p["kind"]])
            checked += 1
        for b in spec.bases.values():
            if b.kinetix:
                base = C.job_config(tuple(G.command_args(spec, tmp_path, G.Job("base", "b", base=b.name))["args"]))
                kx = spec.kinetix[b.kinetix]
                assert base.task.name == load_config([f"recipe={kx.recipe}"]).task.name, (name, b.name)
    assert checked > 100


def test_kinetix_scale_is_issue_27s_plan(tmp_path):
    spec = S.load("kinetix_scale", ROOT)
    levels = ("h17_unicycle", "mjc_swimmer", "mjc_half_cheetah")
    assert set(spec.stages) == set(levels) == set(spec.kinetix)
    for level in levels:
        kx = spec.kinetix[level]
        assert len(kx.expert_seeds) >= 4 and kx.expert_steps >= 65_536_000
        jobs = {j.key: j for j in G.all_jobs(spec, [level])}
        kinds = [j.kind for j in jobs.values()]
        assert kinds.count("expert") == len(kx.expert_seeds) and kinds.count("demos") == 1
        base = next(j for j in jobs.values() if j.kind == "base")
        assert base.deps == (f"demos_{level}",)
        cfg = C.job_config(tuple(G.command_args(spec, tmp_path, base)["args"]))
        assert cfg.policy.backbone == "mixer" and cfg.pretrain.ema
        assert int(cfg.pretrain.max_steps) * int(cfg.pretrain.batch_size) >= 8_000_000
        fts = {j.finetune for j in jobs.values() if j.kind == "finetune"}
        assert fts == {"paper", "official", "ttrtc"}
        cells = {(j.d, h) for j in jobs.values() if j.kind == "eval" for h in G.horizons(spec, spec.stages[level], j.d, j.row, 0)}
        assert cells == {(d, h) for d in range(5) for h in range(max(1, d), 8 - d + 1)}  # RTC's sweep, P = 8
        assert spec.stages[level].episodes == 256
