"""``remac-ft fit recipe=NAME remac.preset=auto``: every candidate finetune (and its A2C2
head) trained beside the run, chosen on validation episodes, reported on test episodes.

Layout::

    RUN/base                         the base (pretrained first when missing)
    RUN/auto/<finetune>/base         a link to RUN/base (each candidate directory is a run)
    RUN/auto/<finetune>/{remac,ttrtc} its finetune; a2c2/<role> its head
    RUN/auto/<finetune>/validation.json  its validation rows (written last: the resume marker)
    RUN/select.json                  the rule, the validation table, the choice, the test rows

Each candidate finetune resolves its own preset over the recipe: under ``auto`` the
candidates' preset keys replace the recipe's values for those keys (the recipe's other keys,
sizes and training lengths included, stay). A finetune whose ``validation.json`` exists is
skipped on a rerun (and a finetune or head already written is not trained again), so an
interrupted selection resumes per candidate. Validation uses ``eval.seed = auto.validation_seed``
and test ``auto.test_seed`` (remac_ft.seeds: VALIDATION_EVAL_SEED, TEST_EVAL_SEED): nothing is
chosen on the episodes it is reported on.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from omegaconf import OmegaConf

from remac_ft.auto.candidates import EVAL_METHODS, candidate_name, check_finetunes, choose
from remac_ft.checkpoint import CONFIG_FILE
from remac_ft.execution.report import write_json

AUTO_DIR = "auto"
SELECT_FILE = "select.json"


def _candidate_cfg(cfg, f, cand_dir: Path):
    from remac_ft.config.checks import validate
    from remac_ft.config.loader import _apply_preset, _resolve_ttrtc_time

    c = cfg.copy()
    OmegaConf.set_struct(c, True)
    c.run_dir = str(cand_dir)
    c.resume = False
    if f.method is not None:
        c.remac.method = f.method
        if f.preset is not None:
            c.remac.preset = f.preset
            _apply_preset(c, set())  # the candidate's preset decides its keys
        for k, v in {**f.keys, **f.eval_keys}.items():
            OmegaConf.update(c, k, v, merge=False)
        _resolve_ttrtc_time(c, set())
        validate(c)
    return c


def _applicable(cfg, f) -> str | None:
    """Why a finetune cannot apply to this policy (None: it can)."""
    from remac_ft.config.policy_section import policy_field_defaults

    if f.method == "ttrtc":
        fields = policy_field_defaults(cfg.policy.get("type"))
        if fields is not None and "prefix_time" not in fields:
            return f"training-time RTC needs per-token time, which the {cfg.policy.type} policy does not have"
    if f.method == "vlash":
        from remac_ft.kinetix.levels import is_kinetix_task

        if is_kinetix_task(cfg.task.name) or cfg.task.obs == "symbolic":
            return "VLASH needs actions that are joint targets in the state's units (not Kinetix's motor commands)"
    return None


def _link_base(run_dir: Path, cand_dir: Path) -> None:
    cand_dir.mkdir(parents=True, exist_ok=True)
    link = cand_dir / "base"
    if not link.exists():
        os.symlink(os.path.relpath(run_dir / "base", cand_dir), link)


def _by_delay(res: dict, method: str) -> dict[int, float]:
    return {int(r["delay"]): float(r["success_rate"]) for r in res["by_delay"] if r["method"] == method}


def _evaluate(cand_cfg, ckpt: Path, methods: list[str], seed: int, out: Path) -> dict:
    from remac_ft.execution.evaluate import run_eval

    e = cand_cfg.copy()
    OmegaConf.set_struct(e, False)
    e.ckpt, e.out = str(ckpt), str(out)
    e.eval.methods, e.eval.seed = methods, int(seed)
    return run_eval(e)


def _train_candidate(cfg, f, cand_dir: Path, heads: bool) -> None:
    from remac_ft.a2c2.store import head_dir, is_head_dir
    from remac_ft.a2c2.train import run_a2c2
    from remac_ft.remac.fit import train_finetune

    if f.method is not None:  # remac.method's trainer (remac, ttrtc, vlash), skipped when written
        train_finetune(cfg, cand_dir / "base", skip_done=True)
    if heads and len(EVAL_METHODS[f.role]) > 1 and not is_head_dir(head_dir(cand_dir, f.role)):
        hc = cfg.copy()
        OmegaConf.set_struct(hc, False)
        hc.a2c2.on = f.role
        run_a2c2(hc)


def run_auto(cfg) -> dict:
    """Train, validate and choose; returns what ``RUN/select.json`` holds."""
    from remac_ft.config.presets import PRESETS
    from remac_ft.training.pretrain import run_pretrain

    run_dir = Path(cfg.run_dir)
    a = cfg.auto
    finetunes = check_finetunes(list(a.finetunes), tuple(PRESETS))
    heads = bool(a.heads)
    if not (run_dir / "base" / CONFIG_FILE).exists():
        print(f"[remac-ft] no base policy at {run_dir / 'base'}: pretraining it first")
        run_pretrain(cfg)
    table: dict[str, dict[int, float]] = {}
    skipped, where = {}, {}
    for f in finetunes:
        cand_dir = run_dir / AUTO_DIR / f.name
        why = _applicable(cfg, f)
        if why is not None:
            skipped[f.name] = why
            continue
        methods = list(EVAL_METHODS[f.role][: 2 if heads else 1])
        names = [candidate_name(f.name, h) for h in (False, True)][: len(methods)]
        marker = cand_dir / "validation.json"
        if marker.exists():
            print(f"[remac-ft] auto: {f.name} already validated ({marker}); skipping")
            rows = json.loads(marker.read_text())
        else:
            _link_base(run_dir, cand_dir)
            cc = _candidate_cfg(cfg, f, cand_dir)
            print(f"[remac-ft] auto: candidate {f.name} ({f.note})")
            _train_candidate(cc, f, cand_dir, heads)
            res = _evaluate(cc, cand_dir, methods, int(a.validation_seed), cand_dir / "eval_validation")
            rows = {n: {str(d): s for d, s in _by_delay(res, m).items()} for n, m in zip(names, methods)}
            write_json(marker, rows)
        for n, m in zip(names, methods):
            table[n] = {int(d): s for d, s in rows[n].items()}
            where[n] = (f, m, cand_dir)
    winner, vrows = choose(table, float(a.tolerance))
    f, method, cand_dir = where[winner]
    print(f"[remac-ft] auto: chose {winner} (method {method}); reporting it and naive on test episodes")
    cc = _candidate_cfg(cfg, f, cand_dir)
    test_methods = ["naive"] if method == "naive" else ["naive", method]
    res = _evaluate(cc, cand_dir, test_methods, int(a.test_seed), run_dir / "eval_select_test")
    out = {
        "rule": (f"eligible: success >= naive - {a.tolerance} at every d; winner: the highest mean success over "
                 f"d among the eligible (each d the mean over its valid h); ties: the earlier candidate"),
        "cells": {"delays": list(cfg.eval.delays), "horizons": OmegaConf.to_container(cfg.eval.horizons)
                  if OmegaConf.is_config(cfg.eval.horizons) else cfg.eval.horizons,
                  "episodes": int(cfg.eval.episodes)},
        "validation_seed": int(a.validation_seed), "test_seed": int(a.test_seed),
        "candidates": list(table), "skipped": skipped, "validation": vrows,
        "winner": {"candidate": winner, "method": method, "finetune": f.name, "run": str(cand_dir),
                   "preset": f.preset, "keys": dict(f.keys), "a2c2_head": method.endswith("a2c2")},
        "test": {m: {str(d): s for d, s in _by_delay(res, m).items()} for m in test_methods},
        "test_eval": str(run_dir / "eval_select_test"),
    }
    write_json(run_dir / SELECT_FILE, out)
    print(f"[remac-ft] auto: the choice and the validation table are in {run_dir / SELECT_FILE}")
    return out
