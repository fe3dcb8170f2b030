"""Figures stages (the Kinetix pilot's form): measurements recorded one by one into a figures
file (``runs/kinetix_pilot/figures.json``: speed, scout, expert and policy entries, each
written by ``benchmarks/kinetix_pilot.py``), turned into a results file with rows in the row
schema. A new machine starts with an empty runs/, so the committed file is the lasting state:
its sections are kept unless a fresh figure has the same key, and its rows are rebuilt from
its sections (experts: one row each; policies: every (d, h) and the mean over h per d).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

#: the results file's figure sections (figures.json key prefix -> section)
SECTIONS = {"speed": "speed", "scout": "scout", "expert": "experts", "policy": "policies"}


def policy_id(e: dict) -> tuple:
    """What a policy entry is rows of: a newer entry with the same id supersedes an older one."""
    return e["level"], e["run"], e["method"]


def policy_rows(e: dict) -> list[dict]:
    from remac_ft.execution.metrics import mean_over_horizons, wilson_interval

    key = {"task": e["level"], "variant": e.get("variant", "pilot"), "policy": "flow", "method": e["method"],
           "seeds": [0], "eval_seed": e["config"]["seed"], "run": e["run"]}
    rows = []
    for d in sorted({c["delay"] for c in e["cells"]}):
        cells = [c for c in e["cells"] if c["delay"] == d]
        for c in cells:
            lo, hi = wilson_interval(c["successes"], c["episodes"])
            rows.append({**key, "d": d, "h": c["horizon"], "success": c["success_rate"], "ci_low": lo, "ci_high": hi,
                         "episodes": c["episodes"]})
        m = mean_over_horizons(cells)
        rows.append({**key, "d": d, "h": "mean", "success": m["success_rate"], "ci_low": m["success_ci"][0],
                     "ci_high": m["success_ci"][1], "episodes": m["episodes"],
                     "horizons": [c["horizon"] for c in cells]})
    return rows


def command_of(fig: dict, tail: str) -> str | None:
    """The commands that made the fresh figures, then ``tail``; None when there are none."""
    trains = [e["train_command"] for k, e in fig.items() if k.startswith("expert:") and e.get("train_command")]
    made = [*trains, *[c.split(" --train-command")[0] for c in fig.get("commands", [])]]
    return " && ".join([*made, tail]) if made else None


def write_results(out: Path, fig: dict, command: str | None, note: str) -> dict:
    """The results file from the fresh figures *and* the committed file's (a fresh figure
    replaces the committed one of the same key). ``command`` None keeps the committed one."""
    old = json.loads(out.read_text()) if out.exists() else {}
    sec = {name: dict(old.get(name, {})) for name in SECTIONS.values()}
    fresh = {policy_id(v) for k, v in fig.items() if k.startswith("policy:")}
    sec["policies"] = {k: v for k, v in sec["policies"].items() if policy_id(v) not in fresh}
    for k, v in fig.items():
        name = SECTIONS.get(k.split(":", 1)[0])
        if name:
            sec[name][k] = v
    rows = []
    for key, e in sorted(sec["experts"].items()):
        h = e["heldout"]
        steps = h.get("env_steps", e["env_steps"])  # the evaluated checkpoint's
        rows.append({"task": e["level"], "variant": f"pilot_expert_{steps}_steps", "policy": "ppo_expert",
                     "method": "expert (every step, no chunking)", "d": 0, "h": 1, "success": h["solve_rate"],
                     "ci_low": h["ci"][0], "ci_high": h["ci"][1], "episodes": h["episodes"], "seeds": h["seeds"],
                     "expert": e["expert_dir"], "env_steps": steps, "train_wall_s": e["train_wall_s"]})
    for key, e in sorted(sec["policies"].items()):
        rows += policy_rows(e)
    proj = {}
    # the projection uses the RTC levels' experts (the medium pilot level is far cheaper per step)
    sps = [e["ppo_steps_per_s_steady"] for e in sec["experts"].values() if "/" not in e["level"]]
    sps = sps or [e["ppo_steps_per_s_steady"] for e in sec["experts"].values()]
    if sps:
        s = float(np.mean(sps))
        proj = {"ppo_steps_per_s_used": round(s, 1),
                "rtc_protocol_hours (8 seeds x 12 levels x 65 M steps)": round(8 * 12 * 65e6 / s / 3600, 1),
                "issue_pilot_hours (4 levels x 2 seeds x 16 M steps)": round(4 * 2 * 16e6 / s / 3600, 1),
                "issue_pilot_hours (3 levels x 2 seeds x 10 M steps)": round(3 * 2 * 10e6 / s / 3600, 1),
                "one_level_first_sitting_hours (1 seed x 5 M steps)": round(5e6 / s / 3600, 1)}
    commands = list(dict.fromkeys([*old.get("commands", []), *fig.get("commands", [])]))
    res = {"command": command if command is not None else old.get("command", ""), "commands": commands, "rows": rows,
           **sec, "projection": proj, "note": note}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(res, indent=1))
    os.replace(tmp, out)
    return res


def report(spec, root: Path, name: str, out: Path | None = None, figures: Path | None = None) -> dict:
    """A figures stage's results file (``out``, ``figures`` override where it goes and reads)."""
    st = spec.stages[name]
    figs = Path(figures) if figures is not None else Path(root) / st.figures
    fig = json.loads(figs.read_text()) if figs.exists() else {}
    out = out or Path(root) / spec.results_dir / st.file
    return write_results(out, fig, command_of(fig, st.command or f"remac-ft study report {spec.name}"), st.note)
