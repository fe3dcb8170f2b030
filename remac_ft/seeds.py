"""Seed ranges: data-generation and evaluation seeds never overlap.

A data set made with ``seed=s`` tries environment seeds ``s * 100_000 + k`` (k = 0, 1, ...);
evaluation with ``seed=e`` uses ``EVAL_BASE + e * 100_000 + i``. ``EVAL_BASE`` sits above
every data seed a ``seed`` below 20,000 can produce, so no evaluation episode ever
reuses an object placement that a demonstration was recorded on.
"""

DATA_STRIDE = 100_000
EVAL_BASE = 2_000_000_000
MAX_SEED = 2**32 - 1


def data_seed(seed: int, k: int) -> int:
    if not 0 <= seed < 20_000:
        raise ValueError(f"data seed must be in [0, 20000), got {seed}")
    return seed * DATA_STRIDE + k


def eval_seeds(seed: int, episodes: int) -> list[int]:
    if not 0 <= seed < 20_000:
        raise ValueError(f"eval seed must be in [0, 20000), got {seed}")
    return [EVAL_BASE + seed * DATA_STRIDE + i for i in range(episodes)]


def is_eval_seed(env_seed: int) -> bool:
    return env_seed >= EVAL_BASE


#: evaluation seed ranges (``eval.seed``) by role. Choices (a hyperparameter, a variant, a
#: default) are made on VALIDATION episodes; figures are reported on TEST episodes, on which
#: nothing was chosen. ``eval.seed=0`` is the range the earlier benchmark tables used (and
#: chose on), so it is neither.
VALIDATION_EVAL_SEED = 1
TEST_EVAL_SEED = 2
