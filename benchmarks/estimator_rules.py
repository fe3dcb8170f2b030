"""The delay estimators' underestimates on recorded robot traces (issue 29): how often the
true delay exceeded the estimate under each rule, on the same measured delay sequences.

A query's measured delay does not depend on the estimate it carried (the estimate only
moves which prefix rows the policy holds), so every rule can be scored offline on one
recording: per episode, the estimator is fed the measured delays in order and each query's
delay is compared with the estimate it would have sent. The rule the robot ran is
re-derived first and must match the recorded count (a check on the replay, not a model).

    python benchmarks/estimator_rules.py runs/deploy_replay/dyn/real_*ms.json runs/deploy_replay/tc/real_*ms.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from remac_ft.execution.estimate import DelayEstimator

RULES = {
    "predictive p95 of 40 (default)": {"window": 40, "quantile": 0.95, "rank": "predictive"},
    "empirical p95 of 20 (before)": {"window": 20, "quantile": 0.95, "rank": "empirical"},
    "predictive p95 of 20": {"window": 20, "quantile": 0.95, "rank": "predictive"},
    "window max of 5 (RTC's rule)": {"window": 5, "quantile": 1.0, "rank": "empirical", "cold_start": 0},
}


def score(episodes: list[dict], settings: dict, carry: bool = False) -> tuple[int, int, list[int]]:
    """(underestimates, queries, estimates sent) of one rule (``settings``: DelayEstimator's
    keys, the recording's cold start where it names none) over a recording's episodes;
    ``carry``: one estimator for the whole recording (its window kept across episodes, the
    cold start only the recording's first queries) instead of a fresh one per episode."""
    under = queries = 0
    sent = []
    est = None
    for ep in episodes:
        rec = ep["trace"]
        recorded = ep.get("estimator") or {}
        if est is None or not carry:
            est = DelayEstimator.recorded({"cold_start": recorded.get("cold_start", 1), **settings})
            est.prior = int(recorded.get("prior", 0))
        for q in rec[1:]:  # record 0: the episode's first chunk, before the clock
            e = est.estimate()
            sent.append(e)
            under += int(q["delay"] > e)
            queries += 1
            est.observe(int(q["delay"]))
    return under, queries, sent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", help="remac-ft robot out= files")
    ap.add_argument("--markdown", action="store_true", help="one table row per file (the docs' table)")
    args = ap.parse_args(argv)
    if args.markdown:
        cols = [(n, c) for n in RULES for c in (False, True) if "RTC" not in n]
        print("| cell | " + " | ".join(f"{n.split(' (')[0]}{', carried' if c else ''}" for n, c in cols) + " |")
        print("|---" * (len(cols) + 1) + "|")
    for f in args.files:
        res = json.loads(Path(f).read_text())
        eps = res["episodes"]
        ran = {k: v for k, v in eps[0]["estimator"].items() if k in ("window", "quantile", "rank", "cold_start")}
        ran_carry = any("carried" in (ep.get("estimator") or {}) for ep in eps)
        recorded = sum(int(q.get("underestimate", False)) for ep in eps for q in ep["trace"][1:])
        u, n, _ = score(eps, ran, carry=ran_carry)
        if u != recorded:
            print(f"{f}: re-derived {u} underestimates, the robot recorded {recorded}", file=sys.stderr)
            return 1
        if args.markdown:
            vals = []
            for name, carry in cols:
                u, n, _ = score(eps, RULES[name], carry)
                vals.append(f"{100 * u / max(n, 1):.1f} %")
            cell = Path(f).parent.name + " " + Path(f).stem.removeprefix("real_").replace("_", " ")
            print(f"| {cell} | " + " | ".join(vals) + " |")
            continue
        cells = []
        for name, rule in RULES.items():
            for carry in (False, True):
                u, n, sent = score(eps, rule, carry)
                cells.append(f"{name}{', carried across episodes' if carry else ''}: {u}/{n} = "
                             f"{100 * u / max(n, 1):.1f} % (mean estimate {sum(sent) / max(len(sent), 1):.2f})")
        print(f"{f} (ran {ran}{', carried' if ran_carry else ''}):\n  " + "\n  ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
