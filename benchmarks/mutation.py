"""Mutation testing of REMAC's core with mutmut (issue 33; a script, not CI: too slow).

Tool: mutmut==3.8.1 (pinned here, not a product dependency). It is installed beside the
project, not into its environment:

    pip install --target /tmp/mutmut_pkgs mutmut==3.8.1   # then drop the copies of pytest,
    # click, rich, ... the project's environment already has (the script only needs
    # mutmut, libcst, textual, setproctitle and coverage from there)
    python benchmarks/mutation.py --mutmut /tmp/mutmut_pkgs --cap-s 2400 \
        --out benchmarks/results/mutation.json

Each group mutates some product modules and runs only the test files that claim them
(mutmut 3 then runs, per mutant, only the tests that execute the mutated function). A
group runs in a scratch copy of the tree (``--work``), so the project's own setup.cfg
never carries a [mutmut] section. One core (``--max-children 1``), ``nice 10``, and a hard
wall cap over all groups (``--cap-s``; a group cut short reports its mutants as ``not
checked``). The JSON holds killed / survived / timeout / no tests / not checked per module
and every survivor with its diff; ``EQUIVALENT`` below names the survivors that no test can
kill, each with a one-line reason, and the report counts them apart.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# group -> (modules mutated, test files run). Slow end-to-end files (test_fit_merge,
# test_resume, test_deploy's subprocess tests) are left out: they would dominate the time.
GROUPS = {
    "remac": (["remac_ft/remac/module.py", "remac_ft/remac/schedules.py", "remac_ft/remac/losses.py",
               "remac_ft/remac/ttrtc.py", "remac_ft/remac/lora.py"],
              ["tests/test_remac_pieces.py", "tests/test_core_guards.py", "tests/test_remac_module.py",
               "tests/test_ttrtc.py"]),
    "execution": (["remac_ft/execution/executor.py", "remac_ft/execution/strategies.py"],
                  ["tests/test_executor.py", "tests/test_execution_core.py", "tests/test_strategies.py",
                   "tests/test_core_guards.py"]),
    "policies": (["remac_ft/policies/base.py", "remac_ft/policies/flow/model.py", "remac_ft/policies/flow/config.py"],
                 ["tests/test_policies.py", "tests/test_core_guards.py", "tests/test_fixed_time.py",
                  "tests/test_remac_pieces.py"]),
    "server": (["remac_ft/deploy/server.py"],
               ["tests/test_serve_core.py", "tests/test_deploy.py", "-m", "not slow"]),
}

STATUS = {1: "killed", 3: "killed", 0: "survived", 5: "no tests", 33: "no tests", 34: "skipped",
          36: "timeout", 24: "timeout", -24: "timeout", 152: "timeout", 255: "timeout", None: "not checked"}

# survivors no test can kill: mutant name -> one-line reason (reviewed by hand)
_M, _S, _E = "remac_ft.remac.module.xǁRemacModuleǁ", "remac_ft.execution.strategies.", "remac_ft.execution.executor."
_NO_PREFIX = "equivalent: with prefix=None predict_chunk reads neither the delay nor the method's hold"
_PRUNE = ("equivalent: pruning expired chunks only bounds memory; every read filters chunks by arrival and "
          "coverage, and under a valid (d, h) the newest chunk never expires")
EQUIVALENT: dict[str, str] = {
    **{f"{_M}base_samples__mutmut_{i}": _NO_PREFIX for i in (9, 13, 14, 15, 24)},
    **{f"{_M}base_samples__mutmut_{i}": _NO_PREFIX for i in (34, 38, 39, 40, 42)},
    **{f"remac_ft.remac.ttrtc.x_ttrtc_delays__mutmut_{i}": "equivalent: with anneal false delay_interval returns "
       "[q_min, q_max] without reading progress (and None is as falsy as False)" for i in (2, 7)},
    **{f"remac_ft.remac.lora.x_load_adapter__mutmut_{i}": "equivalent: is_trainable defaults to False, and None "
       "is as falsy" for i in (40, 43)},
    "remac_ft.policies.base.xǁPolicyConfigǁfrom_dict__mutmut_16": "equivalent: difflib's default n is 3",
    **{f"{_M}on_after_backward__mutmut_{i}": "equivalent in outcome: the gradient check runs every step instead "
       "of once and passes wherever the first one did" for i in (1, 2)},
    f"{_M}validation_step__mutmut_3": "equivalent: use_cache=None is as falsy as False",
    "remac_ft.remac.ttrtc.x_ttrtc_delays__mutmut_15": "equivalent: delay_interval ignores progress when anneal=False",
    **{f"remac_ft.remac.ttrtc.x_ttrtc_loss__mutmut_{i}": "equivalent: any getattr default other than 'clean' "
       "refuses the same policies" for i in (4, 7, 10, 11)},
    "remac_ft.remac.ttrtc.x_ttrtc_loss__mutmut_47": "equivalent: training_terms' prefix_input defaults to 'clean'",
    "remac_ft.remac.lora.x_save_adapter__mutmut_4": "equivalent: peft's save_pretrained defaults to "
    "safe_serialization=True",
    f"{_E}xǁ_Trackǁ__init____mutmut_4": "equivalent: tr.last is written at every step before sync's hold reads it",
    **{f"{_E}x__action__mutmut_{i}": _PRUNE for i in (4, 5, 6, 7, 12)},
    **{f"{_S}xǁStrategyǁ_delay_arg__mutmut_{i}": "equivalent: an int64 array converts to torch.long anyway"
       for i in (7, 10)},
    **{f"remac_ft.deploy.server.xǁPolicyServerǁstop__mutmut_{i}": "equivalent in outcome: the grace period only "
       "bounds how long in-flight calls may finish before the stop" for i in (1, 2)},
    "remac_ft.policies.flow.model.xǁFlowPolicyǁtraining_terms__mutmut_80": "equivalent: TrainTerms.logs "
    "defaults to {}",
    **{f"{_S}xǁBidirectionalDecodingǁ__init____mutmut_{i}": "equivalent: ChunkPolicy defines stochastic, so "
       "getattr's default is never read" for i in (15, 18, 21)},
    **{f"{_S}xǁBidirectionalDecodingǁpropose__mutmut_{i}": "equivalent: without a prefix _sample reads neither "
       "delays nor horizon" for i in (3, 4)},
    f"{_S}xǁTemporalEnsembleǁ__init____mutmut_9": "equivalent: method defaults to 'none', temporal ensembling's "
    "only method",
}

DEVICE = "equivalent on CPU: device placement is a no-op where every tensor is on the CPU (CI); a GPU run kills it"
SYNC = "equivalent in one process: sync_dist only reduces across DDP ranks"
MESSAGE = ("message text only: the tests match an error message's key phrase, not every word "
           "(not equivalent; listed apart)")


# survivors that change only what a message says, found by hand (the pattern rules miss them)
MESSAGE_ONLY = {
    "remac_ft.policies.base.xǁPolicyConfigǁfrom_dict__mutmut_18",  # one more "did you mean" suggestion
    # the kind named for a policy without a policy_type
    "remac_ft.execution.strategies.xǁBidirectionalDecodingǁ__init____mutmut_24",
}


def explain(name: str, diff: list[str]) -> tuple[str | None, str | None]:
    """(kind, one-line reason) of a survivor: kind "equivalent" (no test can tell), "message"
    (only an error message's wording changes) or None (unexplained: a test should kill it)."""
    if name in EQUIVALENT:
        return "equivalent", EQUIVALENT[name]
    if name in MESSAGE_ONLY:
        return "message", MESSAGE
    minus = [ln[1:] for ln in diff if ln.startswith("-")]
    plus = [ln[1:] for ln in diff if ln.startswith("+")]
    a, b = (re.sub(r"\s+", "", " ".join(x)).replace(",)", ")") for x in (minus, plus))
    nodev = lambda x: re.sub(r",?device=[^,)]+", "", x)  # noqa: E731
    if "device=" in a and (nodev(a) == nodev(b) or re.sub(r"device=[^,)]+", "device=None", a) == b):
        return "equivalent", DEVICE
    if ".to(None)" in b and re.sub(r"\.to\((?:[^()]|\([^()]*\))*\)", ".to(None)", a) == b:
        return "equivalent", DEVICE
    nosync = lambda x: re.sub(r",?sync_dist=\w+", "", x)  # noqa: E731
    if "sync_dist" in a and nosync(a) == nosync(b):
        return "equivalent", SYNC
    lit = r"f?\"(?:[^\"\\]|\\.)*\""
    la, lb = re.findall(lit, " ".join(minus)), re.findall(lit, " ".join(plus))
    if len(minus) == len(plus) == 1:
        if re.search(r"raise\w*[\w.]*\(None\)", b) or (re.search(r"raise", a) and b.endswith("(None)")):
            return "message", MESSAGE
        if len(la) == len(lb) and re.sub(lit, "S", minus[0]) == re.sub(lit, "S", plus[0]):
            changed = [x for x, y in zip(la, lb) if x != y]
            if changed and all(" " in x for x in changed):
                return "message", MESSAGE
    return None, None


# what the tests read besides the package (recipes, docs/design.md, benchmark helpers)
ALSO_COPY = ("remac_ft", "tests", "recipes", "docs", "benchmarks")

# groups whose tests start gRPC threads: fork the mutants from a clean fork server
FORKSERVER = {"server"}


def _mutmut_cfg(modules: list[str], tests: list[str], forkserver: bool = False) -> str:
    lines = ["", "[mutmut]", "source_paths = remac_ft", "only_mutate ="]
    lines += [f"    {m}" for m in modules]
    lines += ["also_copy ="] + [f"    {d}/" for d in ALSO_COPY[2:]]
    lines += ["pytest_add_cli_args_test_selection ="] + [f"    {t}" for t in tests]
    lines += ["pytest_add_cli_args = -p no:cacheprovider", "use_git_change_detection = false",
              "timeout_multiplier = 10.0"]
    if forkserver:
        lines.append("process_isolation = forkserver")
    return "\n".join(lines + [""])


def prepare(work: Path, modules: list[str], tests: list[str], forkserver: bool = False) -> None:
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ALSO_COPY:
        shutil.copytree(ROOT / name, work / name, ignore=ignore)
    for name in ("setup.cfg", "pyproject.toml"):
        shutil.copy(ROOT / name, work / name)
    with open(work / "setup.cfg", "a") as f:
        f.write(_mutmut_cfg(modules, tests, forkserver))


def _env(mutmut_path: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(PYTHONPATH=mutmut_path, OMP_NUM_THREADS="1", MUJOCO_GL="egl", TERM="dumb")
    return env


def collect(work: Path, modules: list[str], mutmut_path: str) -> tuple[dict, list[dict]]:
    per_module, survivors = {}, []
    for mod in modules:
        meta = work / "mutants" / (mod + ".meta")
        counts: Counter = Counter()
        if meta.exists():
            codes = json.loads(meta.read_text())["exit_code_by_key"]
            for name, code in codes.items():
                status = STATUS.get(code, "suspicious")
                counts[status] += 1
                if status == "survived":
                    diff = subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=work,
                                          env=_env(mutmut_path), capture_output=True, text=True).stdout
                    lines = _short(diff)
                    kind, reason = explain(name, lines)
                    survivors.append({"module": mod, "mutant": name, "diff": lines, "kind": kind, "reason": reason})
        per_module[mod] = dict(counts)
    return per_module, survivors


def _short(diff: str) -> list[str]:
    return [ln for ln in diff.splitlines() if re.match(r"^[-+](?![-+])", ln)]


def markdown(data: dict) -> str:
    """docs/results/mutation.md from the JSON: the table per module and the survivors."""
    out = ["# Mutation testing of the core (issue 33)", "",
           f"`{data['command']}` with {data['summary']['tool']} (one core, nice 10, wall cap). "
           "Score = (killed + timeout) / (killed + survived + timeout); *no tests*: no selected test "
           "executes the function; *not checked*: the wall cap ended the group first.", "",
           "| module | killed | survived | timeout | no tests | not checked | score |",
           "|---|---:|---:|---:|---:|---:|---:|"]
    for g, r in data["groups"].items():
        for mod, c in r["modules"].items():
            if c.get("not reached"):
                out.append(f"| {mod} | – | – | – | – | all | not reached |")
                continue
            k, s, t = c.get("killed", 0), c.get("survived", 0), c.get("timeout", 0)
            score = f"{(k + t) / (k + s + t):.0%}" if k + s + t else "–"
            out.append(f"| {mod} | {k} | {s} | {t} | {c.get('no tests', 0)} | {c.get('not checked', 0)} | {score} |")
    out += ["", "Not reached: `remac/fit.py`, `merge.py` and `export.py` are not in any group (only the "
            "slow end-to-end files test them); `deploy/server.py`'s `load_served` shows as *no tests* for the "
            "same reason (only the CLI subprocess tests load a run). The *not checked* mutants are the ones "
            "the wall cap cut off: the groups ran in slices on a 2-core machine shared with other jobs, so "
            "the score covers the mutants that were checked, in mutmut's order, not the whole module."]
    sm = data["summary"]
    out += ["", f"Totals: {sm['totals']}; score {sm['score']}; survived {sm['survived_fraction']} of the "
            f"checked mutants, {sm['survived_fraction_without_equivalent']} once the equivalent ones are "
            f"set aside. Survivors by kind: {sm['survivors_by_kind']}.", "", "## Survivors", ""]
    for g, r in data["groups"].items():
        for sv in r.get("survivors", []):
            change = " / ".join(x.strip() for x in sv["diff"])[:220].replace("|", "\\|")
            out.append(f"- `{sv['mutant']}` ({sv['kind'] or 'unexplained'}): `{change}`"
                       + (f" — {sv['reason']}" if sv.get("reason") and sv["kind"] == "equivalent"
                          and sv["reason"] not in (DEVICE, SYNC) else ""))
    out += ["", "Reasons: *equivalent (device)*: " + DEVICE + "; *equivalent (sync_dist)*: " + SYNC
            + "; *message*: " + MESSAGE + ".", ""]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--groups", nargs="*", default=list(GROUPS), choices=list(GROUPS))
    ap.add_argument("--mutmut", default="/tmp/mutmut_pkgs", help="where mutmut==3.8.1 was pip-installed (--target)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/remac_mutation"))
    ap.add_argument("--cap-s", type=float, default=2400.0, help="wall-clock cap over all groups")
    ap.add_argument("--slice-s", type=float, default=None,
                    help="at most this long per group (default: what is left of --cap-s)")
    ap.add_argument("--keep", action="store_true",
                    help="continue a group's earlier run under --work (mutmut skips the mutants it already checked)")
    ap.add_argument("--rerun-survivors", action="store_true",
                    help="copy the current tests into each group's earlier run and check its survivors again")
    ap.add_argument("--collect-only", action="store_true",
                    help="re-read the finished runs under --work (after editing EQUIVALENT) without running")
    ap.add_argument("--md", type=Path, help="also write the markdown report here (docs/results/mutation.md)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "mutation.json")
    args = ap.parse_args(argv)
    t_end = time.time() + args.cap_s
    old = json.loads(args.out.read_text()) if args.out.exists() else {}
    results = dict(old.get("groups", {}))
    for g in args.groups:
        modules, tests = GROUPS[g]
        left = int(min(t_end - time.time(), args.slice_s or float("inf")))
        if left < 60:
            results[g] = {"modules": {m: {"not reached": True} for m in modules}, "note": "wall cap reached first"}
            continue
        work = args.work / g
        if args.collect_only:
            per_module, survivors = collect(work, modules, args.mutmut)
            results.setdefault(g, {"tests": tests}).update(modules=per_module, survivors=survivors)
            continue
        names = []
        if args.rerun_survivors and (work / "mutants").exists():
            # the tests written since: fresh copies, then only the earlier survivors run again
            for name in ALSO_COPY[1:]:
                shutil.rmtree(work / name, ignore_errors=True)
                shutil.copytree(ROOT / name, work / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
            for mod in modules:
                meta = work / "mutants" / (mod + ".meta")
                if meta.exists():
                    names += [k for k, v in json.loads(meta.read_text())["exit_code_by_key"].items() if v == 0]
            if not names:
                continue
        elif not (args.keep and (work / "mutants").exists()):
            prepare(work, modules, tests, g in FORKSERVER)
        t0 = time.time()
        log = open(args.work / f"{g}.log", "a")
        rc = subprocess.run(["nice", "-n", "10", "timeout", str(left), sys.executable, "-m", "mutmut", "run",
                             "--max-children", "1", *names], cwd=work, env=_env(args.mutmut), stdout=log,
                            stderr=subprocess.STDOUT).returncode
        log.close()
        per_module, survivors = collect(work, modules, args.mutmut)
        results[g] = {"tests": tests, "modules": per_module, "survivors": survivors, "wall_s": round(time.time() - t0),
                      "cut_by_cap": rc == 124, "mutmut_rc": rc}
        print(f"[{g}] {per_module} in {time.time() - t0:.0f} s (rc {rc})", flush=True)
    total: Counter = Counter()
    for r in results.values():
        for c in r["modules"].values():
            total.update({k: v for k, v in c.items() if isinstance(v, int)})
    kinds = Counter(s.get("kind") or "unexplained" for r in results.values() for s in r.get("survivors", []))
    tested = total["killed"] + total["survived"] + total["timeout"]
    summary = {"tool": "mutmut==3.8.1", "totals": dict(total), "survivors_by_kind": dict(kinds),
               "score": round((total["killed"] + total["timeout"]) / tested, 4) if tested else None,
               "survived_fraction": round(total["survived"] / tested, 4) if tested else None,
               "survived_fraction_without_equivalent": round((total["survived"] - kinds["equivalent"])
                                                             / max(1, tested - kinds["equivalent"]), 4)
               if tested else None}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"command": "python benchmarks/mutation.py " + " ".join(argv or sys.argv[1:]),
                                    "summary": summary, "groups": results}, indent=1) + "\n")
    if args.md:
        args.md.write_text(markdown(json.loads(args.out.read_text())))
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
