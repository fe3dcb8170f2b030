"""What the delay-sensitive task variants offer, without importing MuJoCo (the config
loader checks recipes against it).

A *strategy* is one mode of a multimodal scripted demonstrator: a distinct way to do the
task that succeeds on its own. ``data.strategies`` lists the mixture; every episode draws
one of them from its seed (``pick_strategy``) and records the name in the episode file
(attribute ``strategy``) and in the manifest. An empty list keeps the task's original
single demonstrator (ACT's waypoint tables), so existing data sets are unchanged.
"""

from __future__ import annotations

import numpy as np

#: task -> strategy -> one-line description
STRATEGIES: dict[str, dict[str, str]] = {
    "transfer_cube": {
        "ref": "ACT's plan: hand-over at (0, 0.50, 0.25) m",
        "high": "hand-over 8 cm higher, at (0, 0.50, 0.33) m",
        "near": "hand-over 6 cm nearer, at (0, 0.44, 0.25) m",
        "quick": "ACT's hand-over point, reached ~25 % sooner (faster pick and transfer)",
    },
    "insertion": {
        "ref": "ACT's plan: the peg meets the socket at (0, 0.50, 0.15) m",
        "high": "meet 7 cm higher, at (0, 0.50, 0.22) m",
        "far": "meet 6 cm further out, at (0, 0.56, 0.15) m",
    },
}
STRATEGIES["transfer_cube_moving"] = STRATEGIES["transfer_cube"]

_STRATEGY_STREAM = 0x5747  # rng stream of the per-episode strategy draw
_NOISE_STREAM = 0xA071  # rng stream of the collection action noise


def task_strategies(task: str) -> dict[str, str]:
    return STRATEGIES.get(task, {})


def check_strategies(task: str, names) -> None:
    """ValueError naming the bad strategy and the valid ones."""
    valid = task_strategies(task)
    known = sorted({s for t in STRATEGIES.values() for s in t})
    seen = set()
    for n in names:
        if n not in known:
            raise ValueError(f"unknown strategy {n!r}; strategies: {', '.join(known)}")
        if n not in valid:
            raise ValueError(
                f"task {task} has no strategy {n!r}; its strategies: {', '.join(valid) or 'none'}"
            )
        if n in seen:
            raise ValueError(f"strategy {n!r} is listed twice; list each strategy once")
        seen.add(n)


def pick_strategy(names, env_seed: int) -> str | None:
    """The strategy of the episode with ``env_seed``: uniform over ``names``, fixed by the seed."""
    names = list(names)
    if not names:
        return None
    rng = np.random.default_rng([int(env_seed), _STRATEGY_STREAM])
    return names[int(rng.integers(len(names)))]


def noise_rng(env_seed: int) -> np.random.Generator:
    """The generator of an episode's collection action noise (fixed by the seed)."""
    return np.random.default_rng([int(env_seed), _NOISE_STREAM])
