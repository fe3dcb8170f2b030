"""A study spec (``studies/NAME.yaml``) read into frozen dataclasses, validated like recipes:
an unknown key is an error naming the nearest valid key, a wrong type names the key and the
type it takes. Nothing is half-loaded: a spec is valid as a whole or raises ``SpecError``.

Layout (every section but ``stages`` optional)::

    note: what the study asks
    runs: runs/mc                 # where finetunes, evaluations and claims go (under the root)
    episodes: 100                 # per cell and training seed (a stage may override)
    num_envs: 15
    kinetix:                      # a Kinetix level's data: PPO experts (a job a seed), then demonstrations
      NAME: {recipe: R, expert_seeds: [0, 1], expert_steps: N, experts_dir: runs/..., data_dir: data/...,
             episodes: N, overrides: [kinetix.num_envs=64, ...]}
    bases:                        # pretrained runs: recipe + overrides + training seed
      NAME: {recipe: R, overrides: [k=v, ...], seed: 0, run_dir: runs/..., kinetix: NAME}
    setups:                       # one policy on one task variant
      NAME: {policy: flow, recipe: R, overrides: [...], bases: {SEED: BASE}, runs: SUBDIR,
             noise: 0.02, task: T, variant: V, chunk: 8}
    finetunes:                    # remac.* overrides on the setup's recipe
      NAME: [remac.preset=paper, ...]
    row_sets:                     # rows shared by several stages
      NAME: [ROW, ...]
    stages:
      NAME: {note, setup, seeds: [0, 1], eval_seed: validation|test, cells: all|[[d, h], ...],
             episodes, results: comparison|own, command, rows: [ROW | ROW_SET_NAME, ...]}
    reports:
      targets: {method: remac_best, sync_as: naive, at_d: 4, peers: {naive: 0.2, rtc: 0.0},
                every_d: {peer: naive, slack: 0.02}, drop: {peer: naive, fraction: 0.5, moonshot: 0.05}}
      select: {stages: [NAME, ...], reference: naive, tolerance: 0.02, exclude: [sync],
               stands_for_reference: [sync]}  # auto's rule over those stages' rows

A ROW is ``{method, harness, finetune, sampling: [k=v], delays, hd_seeds, hd_delays, seeds,
d0_seeds}``: the row's name in the results, the eval method, the finetune it runs on ("" =
the base), its sampling overrides, and the cuts of a CPU budget (``hd_seeds``: seeds that run
only h = d; ``hd_delays``: delays where every seed runs only h = d; ``seeds``: the only seeds
the row runs on; ``d0_seeds``: of ``hd_seeds``, those that still run every h at d = 0).
"""

from __future__ import annotations

import difflib
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path

import yaml

from remac_ft.config.errors import ConfigError
from remac_ft.seeds import TEST_EVAL_SEED, VALIDATION_EVAL_SEED

EVAL_SEEDS = {"validation": VALIDATION_EVAL_SEED, "test": TEST_EVAL_SEED}


class SpecError(ConfigError):
    """A malformed study spec (exit code 2)."""


@dataclass(frozen=True)
class Kinetix:
    """A Kinetix level's data pipeline: one PPO expert job per seed, then one demonstrations job
    (``remac_ft.kinetix.pipeline``); a base naming it pretrains on these demonstrations."""
    name: str
    recipe: str  # the level and its kinetix.* PPO settings
    experts_dir: str  # seed_<S>/ per expert
    data_dir: str
    episodes: int
    expert_seeds: tuple[int, ...]
    expert_steps: int
    overrides: tuple[str, ...] = ()  # more kinetix.* / data.* keys (kinetix.num_envs=64, data.seed=0)

    def args(self, root: Path) -> list[str]:
        """The keys a base on these demonstrations shares with the jobs that make them."""
        return [f"kinetix.experts_dir={Path(root) / self.experts_dir}", f"data.dir={Path(root) / self.data_dir}",
                f"data.episodes={self.episodes}", f"kinetix.expert_seeds=[{','.join(map(str, self.expert_seeds))}]",
                f"kinetix.expert_steps={self.expert_steps}"]


#: the keys a base on a kinetix pipeline takes from it (its own overrides may not set them)
KINETIX_KEYS = ("kinetix.experts_dir", "data.dir", "data.episodes", "kinetix.expert_seeds", "kinetix.expert_steps")


@dataclass(frozen=True)
class Base:
    name: str
    recipe: str
    run_dir: str
    seed: int = 0
    overrides: tuple[str, ...] = ()
    base_from: str = ""  # RUN/base is a link to this other base's (no pretraining of its own)
    finetune: tuple[str, ...] = ()  # a REMAC finetune into RUN/remac (these overrides) after RUN/base
    kinetix: str = ""  # a key of kinetix: pretrained on its demonstrations, after its experts


@dataclass(frozen=True)
class Eval:
    """One explicit evaluation of a ``cells`` stage: a base run, a method, d and its h list."""
    run: str  # a key of bases
    method: str
    delay: int
    horizons: tuple[int, ...]
    overrides: tuple[str, ...] = ()
    tag: str = ""  # names the overrides in the row's variant (RUN+TAG)

    def name(self) -> str:
        hs = "-".join(map(str, self.horizons))
        return f"{self.method.replace('+', '_')}_d{self.delay}_h{hs}" + (f"_{self.tag}" if self.tag else "")


@dataclass(frozen=True)
class Setup:
    name: str
    policy: str
    recipe: str
    bases: tuple[tuple[int, str], ...]
    runs: str
    overrides: tuple[str, ...] = ()  # data overrides of every finetune
    noise: float = 0.0  # the execution noise its evaluations run with (the recipe's)
    task: str = "transfer_cube"
    variant: str = "standard"
    chunk: int = 16

    def base_of(self, seed: int) -> str:
        return dict(self.bases)[seed]


@dataclass(frozen=True)
class Row:
    method: str
    harness: str
    finetune: str = ""
    sampling: tuple[str, ...] = ()
    delays: tuple[int, ...] = (1, 2, 3, 4)
    hd_seeds: tuple[int, ...] = ()
    hd_delays: tuple[int, ...] = ()
    seeds: tuple[int, ...] = ()
    d0_seeds: tuple[int, ...] = ()


@dataclass(frozen=True)
class Stage:
    name: str
    note: str
    eval_seed: int
    setup: str = ""
    rows: tuple[Row, ...] = ()
    seeds: tuple[int, ...] = ()
    evals: tuple[Eval, ...] = ()  # a `cells` stage: explicit evaluations instead of rows x seeds
    cells: tuple[tuple[int, int], ...] = ()  # () = every valid h of each row's delays
    episodes: int = 100
    #: "comparison": merged into method_comparison.json; "own": its own file; "cells": the
    #: study's file of per-run cells (``evals`` stages, no seed pooling), RESULTS/NAME.json
    results: str = "comparison"
    command: str = ""  # the command its results file records ("" = `remac-ft study run NAME stage=S`)


@dataclass(frozen=True)
class GridRow:
    """A row of a grid stage: a finetuned variant evaluated with one method at the stage's h."""
    label: str
    variant: str  # a key of finetunes ("remac" also provides the base)
    method: str
    seed: int = 0
    eval_overrides: tuple[str, ...] = ()


@dataclass(frozen=True)
class GridStage:
    """A grid stage (the REMAC study's form): rows over a delay grid at one h, one recipe,
    cells keyed by row label in RESULTS/study_<stage>.json (+ .md, .png)."""
    name: str
    recipe: str
    horizon: int
    delays: tuple[int, ...]
    rows: tuple[GridRow, ...]
    episodes: int = 100
    eval_overrides: tuple[str, ...] = ()
    note: str = ""
    num_envs: int = 50
    base: str = ""  # a key of base_variants ("" = the recipe's own base, runs/<recipe>/base)
    comparison: tuple[tuple[str, str], ...] = ()  # label -> method in method_comparison.json
    variant: str = "standard"
    command: str = ""
    results: str = "study"
    evals: tuple = ()


@dataclass(frozen=True)
class FiguresStage:
    """Measurements recorded into a figures file, turned into a results file (``figures.py``)."""
    name: str
    figures: str  # the figures file, under the root (e.g. runs/kinetix_pilot/figures.json)
    file: str  # the results file, under results_dir
    note: str = ""
    command: str = ""  # the last command of the file's `command` when fresh figures are written
    results: str = "figures"
    evals: tuple = ()
    episodes: int = 0


@dataclass(frozen=True)
class Targets:
    method: str
    at_d: int = 4
    sync_as: str = ""  # the row whose d = 0 stands in for sync's (naive at d = 0 is sync)
    peers: tuple[tuple[str, float], ...] = ()
    every_d_peer: str = ""
    every_d_slack: float = 0.0
    drop_peer: str = ""
    drop_fraction: float = 0.5
    drop_moonshot: float = 0.05


@dataclass(frozen=True)
class Select:
    """``reports.select``: auto's rule over these stages' rows (remac_ft.studies.select)."""
    stages: tuple[str, ...]
    reference: str = "naive"
    tolerance: float = 0.02
    exclude: tuple[str, ...] = ("sync",)
    stands_for_reference: tuple[str, ...] = ("sync",)  # sync at d = 0 is naive at d = 0


@dataclass(frozen=True)
class Spec:
    name: str
    path: Path
    stages: dict[str, Stage]
    bases: dict[str, Base] = field(default_factory=dict)
    setups: dict[str, Setup] = field(default_factory=dict)
    finetunes: dict[str, tuple[str, ...]] = field(default_factory=dict)
    note: str = ""
    runs: str = "runs/studies"
    num_envs: int = 15
    results_dir: str = "benchmarks/results"
    comparison_file: str = "method_comparison.json"
    targets: Targets | None = None
    select: Select | None = None
    base_variants: dict[str, tuple[str, ...]] = field(default_factory=dict)
    kinetix: dict[str, Kinetix] = field(default_factory=dict)


# ----------------------------------------------------------------------------- validation helpers

def _keys(d, allowed: list[str], where: str, required: tuple[str, ...] = ()) -> dict:
    if not isinstance(d, dict):
        raise SpecError(f"{where}: expected a mapping of {', '.join(allowed)}; got {type(d).__name__}")
    for k in d:
        if k not in allowed:
            near = difflib.get_close_matches(str(k), allowed, n=1, cutoff=0.5)
            hint = f"; did you mean '{near[0]}'?" if near else ""
            raise SpecError(f"{where}: unknown key '{k}'{hint} (valid keys: {', '.join(allowed)})")
    missing = [k for k in required if k not in d]
    if missing:
        raise SpecError(f"{where}: missing the key(s) {', '.join(missing)}")
    return d


def _typed(v, kind, where: str):
    if kind is int and isinstance(v, bool) or not isinstance(v, kind):
        name = {int: "an integer", float: "a number", str: "a string"}.get(kind, str(kind))
        raise SpecError(f"{where}: expected {name}; got {v!r}")
    return v


def _ints(v, where: str) -> tuple[int, ...]:
    if not isinstance(v, list):
        raise SpecError(f"{where}: expected a list of integers, e.g. [0, 1]; got {v!r}")
    return tuple(_typed(x, int, where) for x in v)


def _strs(v, where: str) -> tuple[str, ...]:
    if not isinstance(v, list):
        raise SpecError(f"{where}: expected a list of key=value strings; got {v!r}")
    return tuple(_typed(x, str, where) for x in v)


def _name(v, pool, what: str, where: str) -> str:
    if v not in pool:
        near = difflib.get_close_matches(str(v), list(pool), n=1, cutoff=0.5)
        hint = f"; did you mean '{near[0]}'?" if near else ""
        raise SpecError(f"{where}: unknown {what} '{v}'{hint} ({what}s: {', '.join(pool) or 'none defined'})")
    return v


_CONVERT = {"int": lambda v, w: _typed(v, int, w), "float": lambda v, w: float(_typed(v, (int, float), w)),
            "str": lambda v, w: _typed(v, str, w), "tuple[int, ...]": _ints, "tuple[str, ...]": _strs}


def _dataclass(cls, d: dict, where: str, skip: tuple[str, ...] = (), **extra):
    """``cls`` from the mapping ``d`` (its plain fields: ints, floats, strings and their tuples)."""
    plain = [f for f in fields(cls) if f.name not in skip and f.name not in extra]
    required = tuple(f.name for f in plain if f.default is MISSING and f.default_factory is MISSING)
    _keys(d, [f.name for f in plain], where, required)
    vals = {f.name: _CONVERT[f.type](d[f.name], f"{where}.{f.name}") for f in plain if f.name in d}
    return cls(**vals, **extra)


# ----------------------------------------------------------------------------- loading

TOP = ["note", "runs", "episodes", "num_envs", "results_dir", "comparison_file", "bases", "setups", "finetunes",
       "row_sets", "stages", "reports", "base_variants", "uses", "kinetix"]
#: the sections a spec may take from the specs it `uses` (its own entries win)
SHARED = ("bases", "setups", "finetunes", "row_sets", "base_variants", "kinetix")
GRID_KEYS = ["recipe", "horizon", "delays", "rows", "episodes", "eval_overrides", "note", "num_envs", "base",
             "comparison", "variant", "command"]


def _grid(v: dict, k: str, ws: str, finetunes: dict, base_variants: dict) -> GridStage:
    _keys(v, GRID_KEYS, ws, ("recipe", "horizon", "delays", "rows"))
    if not isinstance(v["rows"], list) or not v["rows"]:
        raise SpecError(f"{ws}.rows: expected a non-empty list of rows")
    rows = tuple(_dataclass(GridRow, r, f"{ws}.rows[{i}]") for i, r in enumerate(v["rows"]))
    for i, r in enumerate(rows):
        _name(r.variant, finetunes, "finetune", f"{ws}.rows[{i}].variant")
    labels = [r.label for r in rows]
    if len(set(labels)) != len(labels):
        raise SpecError(f"{ws}.rows: a label appears twice; a row's label names it in the results")
    comp = v.get("comparison") or {}
    comp = _keys(comp, labels, f"{ws}.comparison")
    if v.get("base"):
        _name(v["base"], base_variants, "base variant", f"{ws}.base")
    return _dataclass(GridStage, {kk: vv for kk, vv in v.items() if kk not in ("rows", "comparison")}, ws,
                      skip=("results", "evals"), name=k, rows=rows,
                      comparison=tuple((str(a), _typed(b, str, f"{ws}.comparison.{a}")) for a, b in comp.items()))
STAGE_KEYS = ["note", "setup", "seeds", "eval_seed", "cells", "episodes", "results", "command", "rows", "evals"]


def _cells(v, where: str) -> tuple[tuple[int, int], ...]:
    if v == "all":
        return ()
    if not isinstance(v, list) or not all(isinstance(c, list) and len(c) == 2 for c in v):
        raise SpecError(f"{where}: expected `all` or a list of [d, h] pairs, e.g. [[0, 4], [4, 4]]; got {v!r}")
    return tuple((_typed(d, int, where), _typed(h, int, where)) for d, h in v)


def _rows(items, row_sets: dict[str, tuple[Row, ...]], finetunes: dict, where: str) -> tuple[Row, ...]:
    if not isinstance(items, list) or not items:
        raise SpecError(f"{where}: expected a non-empty list of rows (mappings) or row_sets names")
    out: list[Row] = []
    for i, it in enumerate(items):
        w = f"{where}[{i}]"
        if isinstance(it, str):
            out += row_sets[_name(it, row_sets, "row set", w)]
            continue
        row = _dataclass(Row, it, w)
        if row.finetune:
            _name(row.finetune, finetunes, "finetune", f"{w}.finetune")
        out.append(row)
    seen = [r.method for r in out]
    dup = sorted({m for m in seen if seen.count(m) > 1})
    if dup:
        raise SpecError(f"{where}: the row(s) {', '.join(dup)} appear twice; a row's method names it in the results")
    return tuple(out)


def _select(d: dict, stages: dict, where: str) -> Select:
    _keys(d, ["stages", "reference", "tolerance", "exclude", "stands_for_reference"], where, ("stages",))
    names = d["stages"]
    if not isinstance(names, list) or not names:
        raise SpecError(f"{where}.stages: list the validation stages auto chooses over, e.g. [flow_select]")
    for n in names:
        _name(n, stages, "stage", f"{where}.stages")
        if stages[n].results not in ("own", "comparison"):
            raise SpecError(f"{where}.stages: stage {n} writes {stages[n].results!r} results; auto's rule needs "
                            f"a stage of method rows (results: own or comparison)")
    kw: dict = {"stages": tuple(str(n) for n in names)}
    if "reference" in d:
        kw["reference"] = _typed(d["reference"], str, f"{where}.reference")
    if "tolerance" in d:
        kw["tolerance"] = float(_typed(d["tolerance"], (int, float), f"{where}.tolerance"))
    for k in ("exclude", "stands_for_reference"):
        if k in d:
            if not isinstance(d[k], list):
                raise SpecError(f"{where}.{k}: a list of methods, e.g. [sync]")
            kw[k] = tuple(str(m) for m in d[k])
    return Select(**kw)


def _targets(d: dict, where: str) -> Targets:
    _keys(d, ["method", "at_d", "sync_as", "peers", "every_d", "drop"], where, ("method",))
    kw: dict = {"method": _typed(d["method"], str, f"{where}.method")}
    if "at_d" in d:
        kw["at_d"] = _typed(d["at_d"], int, f"{where}.at_d")
    if "sync_as" in d:
        kw["sync_as"] = _typed(d["sync_as"], str, f"{where}.sync_as")
    if "peers" in d:
        peers = _keys(d["peers"], list(d["peers"]) if isinstance(d["peers"], dict) else [], f"{where}.peers")
        kw["peers"] = tuple((str(k), float(_typed(v, (int, float), f"{where}.peers.{k}"))) for k, v in peers.items())
    if "every_d" in d:
        e = _keys(d["every_d"], ["peer", "slack"], f"{where}.every_d", ("peer",))
        kw["every_d_peer"], kw["every_d_slack"] = str(e["peer"]), float(e.get("slack", 0.0))
    if "drop" in d:
        e = _keys(d["drop"], ["peer", "fraction", "moonshot"], f"{where}.drop", ("peer",))
        kw["drop_peer"] = str(e["peer"])
        kw["drop_fraction"], kw["drop_moonshot"] = float(e.get("fraction", 0.5)), float(e.get("moonshot", 0.05))
    return Targets(**kw)


def parse(raw, name: str, path: Path) -> Spec:
    """A validated ``Spec`` from the YAML mapping ``raw``."""
    w = f"study {name}"
    _keys(raw, TOP, w, ("stages",))
    episodes = _typed(raw.get("episodes", 100), int, f"{w}: episodes")
    bases = {k: _dataclass(Base, v, f"{w}: bases.{k}", name=k) for k, v in _keys(raw.get("bases") or {}, list(raw.get("bases") or {}), f"{w}: bases").items()}
    setups = {}
    for k, v in (raw.get("setups") or {}).items():
        wk = f"{w}: setups.{k}"
        if not isinstance(v, dict) or not isinstance(v.get("bases"), dict):
            raise SpecError(f"{wk}: expected a mapping with `bases: {{TRAINING_SEED: BASE_NAME}}`")
        sb = tuple((_typed(s, int, f"{wk}.bases"), _name(b, bases, "base", f"{wk}.bases.{s}")) for s, b in v["bases"].items())
        setups[k] = _dataclass(Setup, {kk: vv for kk, vv in v.items() if kk != "bases"}, wk, name=k, bases=sb)
    finetunes = {k: _strs(v, f"{w}: finetunes.{k}") for k, v in (raw.get("finetunes") or {}).items()}
    row_sets: dict[str, tuple[Row, ...]] = {}
    for k, v in (raw.get("row_sets") or {}).items():
        row_sets[k] = _rows(v, row_sets, finetunes, f"{w}: row_sets.{k}")
    stages = {}
    if not isinstance(raw["stages"], dict) or not raw["stages"]:
        raise SpecError(f"{w}: stages must be a non-empty mapping of stage names to stages")
    base_variants = {k: _strs(v, f"{w}: base_variants.{k}") for k, v in (raw.get("base_variants") or {}).items()}
    for k, v in raw["stages"].items():
        ws = f"{w}: stages.{k}"
        if isinstance(v, dict) and "figures" in v:  # a figures stage
            stages[k] = _dataclass(FiguresStage, v, ws, skip=("results", "evals", "episodes"), name=k)
            continue
        if isinstance(v, dict) and "recipe" in v:  # a grid stage
            stages[k] = _grid(v, k, ws, finetunes, base_variants)
            continue
        eval_seed = {"eval_seed": EVAL_SEEDS[_name(_keys(v, STAGE_KEYS, ws, ("eval_seed",))["eval_seed"], EVAL_SEEDS,
                                                 "eval_seed role", f"{ws}.eval_seed")]}
        common = dict(name=k, note=_typed(v.get("note", ""), str, f"{ws}.note"),
                      episodes=_typed(v.get("episodes", episodes), int, f"{ws}.episodes"),
                      command=_typed(v.get("command", ""), str, f"{ws}.command"), **eval_seed)
        if "evals" in v:
            bad = [x for x in ("setup", "seeds", "rows", "cells") if x in v]
            if bad:
                raise SpecError(f"{ws}: a stage of evals names its cells in each evaluation; drop {', '.join(bad)}")
            if v.get("results", "cells") != "cells":
                raise SpecError(f"{ws}.results: a stage of evals writes `cells` results; got {v['results']!r}")
            if not isinstance(v["evals"], list) or not v["evals"]:
                raise SpecError(f"{ws}.evals: expected a non-empty list of evaluations")
            evs = []
            for i, e in enumerate(v["evals"]):
                ev = _dataclass(Eval, e, f"{ws}.evals[{i}]")
                _name(ev.run, bases, "base", f"{ws}.evals[{i}].run")
                evs.append(ev)
            stages[k] = Stage(**common, evals=tuple(evs), results="cells")
            continue
        _keys(v, STAGE_KEYS, ws, ("setup", "seeds", "eval_seed", "rows"))
        setup = setups[_name(v["setup"], setups, "setup", f"{ws}.setup")]
        seeds = _ints(v["seeds"], f"{ws}.seeds")
        missing = [s for s in seeds if s not in dict(setup.bases)]
        if missing:
            raise SpecError(f"{ws}.seeds: setup {setup.name} has no base for training seed(s) {missing}; "
                            f"add them to setups.{setup.name}.bases")
        results = _typed(v.get("results", "comparison"), str, f"{ws}.results")
        _name(results, ["comparison", "own"], "results kind", f"{ws}.results")
        stages[k] = Stage(**common, setup=setup.name, rows=_rows(v["rows"], row_sets, finetunes, f"{ws}.rows"),
                          seeds=seeds, cells=_cells(v.get("cells", "all"), f"{ws}.cells"), results=results)
    kinetix = {k: _dataclass(Kinetix, v, f"{w}: kinetix.{k}", name=k)
               for k, v in _keys(raw.get("kinetix") or {}, list(raw.get("kinetix") or {}), f"{w}: kinetix").items()}
    for k, kx in kinetix.items():
        if not kx.expert_seeds:
            raise SpecError(f"{w}: kinetix.{k}.expert_seeds: list at least one expert seed, e.g. [0, 1]")
    for b in bases.values():
        if b.base_from:
            _name(b.base_from, bases, "base", f"{w}: bases.{b.name}.base_from")
        if b.kinetix:
            _name(b.kinetix, kinetix, "kinetix pipeline", f"{w}: bases.{b.name}.kinetix")
            clash = [o for o in b.overrides if o.split("=", 1)[0] in KINETIX_KEYS]
            if clash:
                raise SpecError(f"{w}: bases.{b.name}.overrides: {', '.join(clash)} is set by kinetix.{b.kinetix}; "
                                f"drop it from the base (or change the pipeline)")
    reports = _keys(raw.get("reports") or {}, ["targets", "select"], f"{w}: reports")
    return Spec(name=name, path=path, stages=stages, bases=bases, setups=setups, finetunes=finetunes,
                note=_typed(raw.get("note", ""), str, f"{w}: note"),
                runs=_typed(raw.get("runs", "runs/studies"), str, f"{w}: runs"),
                num_envs=_typed(raw.get("num_envs", 15), int, f"{w}: num_envs"),
                results_dir=_typed(raw.get("results_dir", "benchmarks/results"), str, f"{w}: results_dir"),
                comparison_file=_typed(raw.get("comparison_file", "method_comparison.json"), str,
                                       f"{w}: comparison_file"),
                targets=_targets(reports["targets"], f"{w}: reports.targets") if "targets" in reports else None,
                select=_select(reports["select"], stages, f"{w}: reports.select") if "select" in reports else None,
                base_variants=base_variants, kinetix=kinetix)


class _Loader(yaml.SafeLoader):
    """safe_load that refuses a key given twice (YAML keeps the last one silently)."""


def _mapping(loader, node, deep=False):
    seen = set()
    for k, _ in node.value:
        key = loader.construct_object(k, deep=deep)
        if key in seen:
            raise SpecError(f"line {k.start_mark.line + 1}: the key '{key}' appears twice in one mapping")
        seen.add(key)
    return loader.construct_mapping(node, deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)


def study_dirs(root: Path) -> list[Path]:
    """Where ``remac-ft study NAME`` looks: ``ROOT/studies``, then the package's own ``studies/``."""
    own = Path(__file__).resolve().parents[2] / "studies"
    return list(dict.fromkeys([Path(root) / "studies", own]))


def available(root: Path) -> list[str]:
    return sorted({p.stem for d in study_dirs(root) if d.is_dir() for p in d.glob("*.yaml")})


def _with_uses(raw, name: str, root: Path, seen: tuple[str, ...] = ()) -> dict:
    """``raw`` with the shared sections of the specs it ``uses`` merged in (its own entries win)."""
    if not isinstance(raw, dict) or "uses" not in raw:
        return raw
    uses = raw["uses"] if isinstance(raw["uses"], list) else [raw["uses"]]
    out = {k: v for k, v in raw.items() if k != "uses"}
    for other in uses:
        if other in seen + (name,):
            raise SpecError(f"study {name}: `uses: {other}` is a cycle ({' -> '.join(seen + (name, other))})")
        base = _with_uses(_read(_find(str(other), root)), str(other), root, seen + (name,))
        for sec in SHARED:
            if base.get(sec):
                out[sec] = {**base[sec], **(out.get(sec) or {})}
    return out


def _find(name_or_path: str, root: Path) -> Path:
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml"):
        p = next((d / f"{name_or_path}.yaml" for d in study_dirs(root) if (d / f"{name_or_path}.yaml").exists()), p)
    if not p.is_file():
        names = available(root)
        near = difflib.get_close_matches(name_or_path, names, n=1)
        hint = f"did you mean {near[0]}? " if near else ""
        raise SpecError(f"no study '{name_or_path}': {hint}studies: {', '.join(names) or 'none'} "
                        f"(a spec is studies/NAME.yaml)")
    return p


def _read(p: Path):
    try:
        return yaml.load(p.read_text(), Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except SpecError as e:
        raise SpecError(f"{p}: {e}") from None
    except yaml.YAMLError as e:
        raise SpecError(f"{p}: not valid YAML: {e}") from None


def load(name_or_path: str, root: Path = Path(".")) -> Spec:
    """The spec named ``NAME`` (``studies/NAME.yaml``) or at a path ending in ``.yaml``."""
    p = _find(name_or_path, root)
    return parse(_with_uses(_read(p), p.stem, root), p.stem, p)
