"""Evaluation reports: ``results.md`` tables and the success / steps-to-success plot.

Files are written atomically (a temporary sibling, then ``os.replace``), so an interrupted
evaluation never leaves a truncated ``results.json`` that a later reader trusts.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

METRICS = (
    ("success_rate", "success rate [95% Wilson]"),
    ("mean_return", "average return"),
    ("steps_to_success", "steps to success (successful episodes)"),
    ("switch_change", "mean |delta a| at chunk switches"),
    ("within_change", "mean |delta a| within chunks"),
    ("jerk", "mean jerk (third difference)"),
)


def atomic_write(path: Path, data: str | bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
    os.replace(tmp, path)


def write_json(path: Path, obj) -> None:
    atomic_write(path, json.dumps(obj, indent=1))


def _fmt(key: str, row: dict | None) -> str:
    if row is None or row.get(key) is None:
        return "-"
    if key == "success_rate":
        lo, hi = row["success_ci"]
        return f"{row[key]:.2f} [{lo:.2f}, {hi:.2f}]"
    if key in ("mean_return", "steps_to_success"):
        return f"{row[key]:.1f}"
    return f"{row[key]:.4f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def summary(res: dict, keys: tuple[str, ...] = ("success_rate", "mean_return")) -> str:
    """The per-d tables of a few metrics (what `remac-ft fit` prints at the end)."""
    by_d = {(r["method"], r["delay"]): r for r in res["by_delay"]}
    lines: list[str] = []
    for key, title in METRICS:
        if key not in keys:
            continue
        rows = [[m] + [_fmt(key, by_d.get((m, d))) for d in res["delays"]]
                for m in res["methods"] if m not in res["not_applicable"]]
        hs = res["horizons"]
        hs = "every valid h, pooled per d" if isinstance(hs, str) else ", ".join(map(str, hs))
        lines += [f"{title} (h = {hs})", ""]
        lines += _table(["method"] + [f"d={d}" for d in res["delays"]], rows) + [""]
    return "\n".join(lines)


def markdown(res: dict) -> str:
    methods, delays = res["methods"], res["delays"]
    by_d = {(r["method"], r["delay"]): r for r in res["by_delay"]}
    cells = {(c["method"], c["delay"], c["horizon"]): c for c in res["cells"]}
    cfg = res["config"]
    lines = [
        f"# Evaluation: {res['task']['name']} ({res['task']['obs']})",
        "",
        f"- checkpoint: `{res['ckpt']}`; chunk size P = {res['chunk_size']}; REMAC q_max = {res['q_max']}",
        f"- {cfg['episodes']} episodes per (method, d, h), eval seed {cfg['seed']}, "
        f"{res['task']['episode_len']} steps" + (" (stopping at success)" if cfg["stop_on_success"] else ""),
        f"- delay model: {cfg['delay_model']}"
        + (f" (window {cfg['window']})" if cfg["delay_model"] == "window_max" else ""),
        f"- perturbations: action noise std {cfg['action_noise_std']}, displacement prob "
        f"{cfg['displace_prob']} (max {cfg['displace_max']} m)",
        "",
        "Per d: mean over the valid h (success pooled over them).",
    ]
    for key, title in METRICS:
        lines += ["", f"## {title}", ""]
        rows = [[m] + [_fmt(key, by_d.get((m, d))) for d in delays] for m in methods if m not in res["not_applicable"]]
        lines += _table(["method"] + [f"d={d}" for d in delays], rows)
    lines += ["", "## per execution horizon (success / average return)"]
    for d in delays:
        hs = sorted({c["horizon"] for c in res["cells"] if c["delay"] == d})
        if not hs:
            continue
        lines += ["", f"### d = {d}", ""]
        rows = []
        for m in methods:
            if m in res["not_applicable"]:
                continue
            row = [m]
            for h in hs:
                c = cells.get((m, d, h))
                row.append("-" if c is None else f"{c['success_rate']:.2f} / {c['mean_return']:.1f}")
            rows.append(row)
        lines += _table(["method"] + [f"h={h}" for h in hs], rows)
    if res["skipped"]:
        lines += ["", "## skipped (d, h) pairs", ""]
        lines += [f"- d={s['delay']}, h={s['horizon']}: {s['reason']}" for s in res["skipped"]]
    if res["not_applicable"]:
        lines += ["", "## not applicable", ""]
        lines += [f"- {m}: {why}" for m, why in res["not_applicable"].items()]
    if res["warnings"]:
        lines += ["", "## warnings", ""] + [f"- {w}" for w in res["warnings"]]
    return "\n".join(lines) + "\n"


def plot(res: dict, path: Path) -> None:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for m in res["methods"]:
        rows = sorted((r for r in res["by_delay"] if r["method"] == m), key=lambda r: r["delay"])
        if not rows:
            continue
        d = [r["delay"] for r in rows]
        sr = np.array([r["success_rate"] for r in rows], dtype=float)
        lo = np.array([r["success_ci"][0] for r in rows], dtype=float)
        hi = np.array([r["success_ci"][1] for r in rows], dtype=float)
        (line,) = ax1.plot(d, sr, marker="o", label=m)
        ax1.fill_between(d, lo, hi, color=line.get_color(), alpha=0.15)
        steps = [np.nan if r["steps_to_success"] is None else r["steps_to_success"] for r in rows]
        ax2.plot(d, steps, marker="o", color=line.get_color(), label=m)
    ax1.set(xlabel="inference delay d (steps)", ylabel="success rate (95% Wilson)", ylim=(-0.02, 1.02),
            title=f"{res['task']['name']}: success vs delay")
    ax2.set(xlabel="inference delay d (steps)", ylabel="steps to success", title="steps to success (successes)")
    for ax in (ax1, ax2):
        ax.set_xticks(res["delays"])
        ax.grid(alpha=0.3)
    if not any(r["steps_to_success"] is not None for r in res["by_delay"]):
        ax2.text(0.5, 0.5, "no successful episode", ha="center", va="center", transform=ax2.transAxes)
    ax1.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    atomic_write(path, buf.getvalue())
