"""Run each deliberately broken core (``benchmarks/core_breaks.py``) against the tests that
claim the behaviour; every break must make at least one of them fail (issue 33). Not CI.

    python benchmarks/check_breaks.py                      # all breaks
    python benchmarks/check_breaks.py hold_paste bid_unscaled
    python benchmarks/check_breaks.py --out benchmarks/results/core_breaks.json

Exit status 1 when a break passes its tests (the tests no longer guard it). The unbroken
product is run first on the same tests: they must pass there.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
G = "tests/test_core_guards.py"

# break -> the tests that claim the behaviour it breaks
TARGETS = {
    "resume_off": ["tests/test_resume.py::test_remac_resume_mid_epoch_is_exact",
                   "tests/test_resume.py::test_pretrain_resume_mid_epoch_is_exact"],
    "hold_paste": [f"{G}::test_held_prefix_conditions_the_generated_rows",
                   "tests/test_policies.py::test_hold_keeps_prefix_exactly"],
    "progress_zero": [f"{G}::test_annealing_reaches_the_module_draws", "tests/test_remac_module.py"],
    "cache_positions": [f"{G}::test_cache_is_keyed_by_dataset_index", "tests/test_remac_module.py"],
    "bid_unscaled": [f"{G}::test_bid_choice_flips_between_raw_and_normalized_units", "tests/test_strategies.py"],
    "delta_fresh_noise": [f"{G}::test_delta_base_pass_is_the_base_without_adapter_on_the_same_noise",
                          "tests/test_remac_module.py"],
    "delta_adapter_on": [f"{G}::test_delta_base_pass_is_the_base_without_adapter_on_the_same_noise",
                         "tests/test_remac_module.py"],
}


def run(tests: list[str], brk: str | None) -> tuple[int, str, float]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "REMAC_BREAK": brk or ""}
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "benchmarks.core_breaks", "-p", "no:cacheprovider", *tests]
    t0 = time.time()
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith(("FAILED", "ERROR"))
             or re.match(r"^\d+ (passed|failed)", ln)]
    return res.returncode, "\n".join(lines), time.time() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("breaks", nargs="*", help=f"which breaks (default all: {', '.join(TARGETS)})")
    ap.add_argument("--out", type=Path, help="write the results as JSON here")
    args = ap.parse_args(argv)
    names = args.breaks or list(TARGETS)
    unknown = [n for n in names if n not in TARGETS]
    if unknown:
        ap.error(f"unknown break {unknown[0]!r}; valid: {', '.join(TARGETS)}")
    rows, bad = [], 0
    for name in names:
        tests = TARGETS[name]
        rc0, out0, _ = run(tests, None)
        rc, out, sec = run(tests, name)
        caught = rc != 0 and rc0 == 0
        bad += not caught
        print(f"[{'caught' if caught else 'MISSED'}] {name}: unbroken rc={rc0}, broken rc={rc} ({sec:.0f} s)")
        print("    " + out.replace("\n", "\n    "))
        rows.append({"break": name, "tests": tests, "unbroken_rc": rc0, "broken_rc": rc, "caught": caught,
                     "broken_output": out.splitlines()})
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        command = " ".join(["python", "benchmarks/check_breaks.py", *(argv or sys.argv[1:])])
        args.out.write_text(json.dumps({"command": command, "rows": rows}, indent=1) + "\n")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
