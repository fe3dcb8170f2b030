"""Which Kinetix levels exist here, and how they compare with RTC's benchmark.

RTC (Black et al., 2025) evaluates on twelve hand-designed large ("l") levels, kept in its
own ``worlds/l/`` folder. kinetix-env 3.0.2 ships eight of them in ``kinetix/levels/l``;
the other four are RTC's own and are not on PyPI. Compared leaf by leaf after loading
(``kinetix.util.saving.load_from_json_file``), the package's copies differ from RTC's:

* six levels only in the left wall's inner edge (x = 0.00 here, -0.05 in RTC's files):
  grasp_easy, h17_unicycle, hard_lunar_lander, mjc_half_cheetah, mjc_swimmer, mjc_walker;
* car_launch: that wall, plus one more active polygon and moved/reshaped shapes in RTC's
  copy (12 state leaves differ);
* chain_lander: that wall, plus one polygon moved and rotated (6 leaves differ).

Static and dynamic parameters (12 polygons, 4 circles, 6 joints, 2 thrusters, frame
skip 2, 256 steps) are identical. A level here is named by its file stem; any level the
package ships (``l/``, ``m/`` or ``s/``, searched in that order) can be used, the small
ones for tests.
"""

from __future__ import annotations

from pathlib import Path

RTC_LEVELS = (
    "grasp_easy", "catapult", "cartpole_thrust", "hard_lunar_lander", "mjc_half_cheetah", "mjc_swimmer",
    "mjc_walker", "h17_unicycle", "chain_lander", "catcher_v3", "trampoline", "car_launch",
)
#: RTC's levels that kinetix-env does not ship, and what it has instead
NOT_SHIPPED = {
    "catapult": "not in kinetix-env 3.0.2",
    "cartpole_thrust": "not in kinetix-env 3.0.2 (it ships hard_cartpole_thrust, a different level)",
    "catcher_v3": "not in kinetix-env 3.0.2",
    "trampoline": "not in kinetix-env 3.0.2",
}
SHIPPED_RTC_LEVELS = tuple(name for name in RTC_LEVELS if name not in NOT_SHIPPED)
#: how the package's copy differs from RTC's (see the module docstring)
DIFFERENCES = {
    **{name: "left wall inner edge at x=0.00 (RTC: -0.05)" for name in
       ("grasp_easy", "h17_unicycle", "hard_lunar_lander", "mjc_half_cheetah", "mjc_swimmer", "mjc_walker")},
    "car_launch": "left wall; RTC's copy has one more active polygon and moved shapes",
    "chain_lander": "left wall; one polygon moved and rotated in RTC's copy",
}
SIZES = ("l", "m", "s")
TASK_PREFIX = "kinetix_"


class LevelError(ValueError):
    """A level name that no installed level file matches."""


def levels_dir() -> Path:
    """kinetix-env's level folder, found without importing it (its import pulls in JAX)."""
    import importlib.util

    spec = importlib.util.find_spec("kinetix")
    if spec is None or not spec.submodule_search_locations:
        raise LevelError('Kinetix tasks need the kinetix extra: pip install -e ".[kinetix]"')
    return Path(list(spec.submodule_search_locations)[0]).resolve() / "levels"


def available_levels() -> dict[str, Path]:
    """Level name -> file; a name present in several sizes resolves to the first of l, m, s."""
    found: dict[str, Path] = {}
    root = levels_dir()
    for size in SIZES:
        for p in sorted((root / size).glob("*.json")):
            found.setdefault(p.stem, p)
    return found


def level_file(name: str) -> Path:
    """The JSON file of level ``name`` (a file stem such as ``h17_unicycle``, or ``s/h0_weak_thrust``)."""
    if "/" in name:
        size, stem = name.split("/", 1)
        p = levels_dir() / size / f"{stem}.json"
        if p.is_file():
            return p
    levels = available_levels()
    if name in levels:
        return levels[name]
    if name in NOT_SHIPPED:
        raise LevelError(f"Kinetix level {name!r} is one of RTC's, but {NOT_SHIPPED[name]}; "
                         f"RTC levels available here: {', '.join(SHIPPED_RTC_LEVELS)}")
    import difflib

    near = difflib.get_close_matches(name, list(levels), n=3)
    hint = f" (did you mean {', '.join(near)}?)" if near else ""
    raise LevelError(f"unknown Kinetix level {name!r}{hint}; RTC's levels shipped here: "
                     f"{', '.join(SHIPPED_RTC_LEVELS)}")


def is_kinetix_task(task: str) -> bool:
    return str(task).startswith(TASK_PREFIX)


def task_level(task: str) -> str:
    """``kinetix_h17_unicycle`` -> ``h17_unicycle``."""
    if not is_kinetix_task(task):
        raise LevelError(f"{task!r} is not a Kinetix task (those are named {TASK_PREFIX}<level>)")
    return str(task)[len(TASK_PREFIX):]
