"""Exact resume: a run stopped at a checkpoint and resumed with ``resume=true`` trains the
same batches with the same random draws as a run that was never stopped.

Lightning restores the weights, the optimizer, the schedule and the step counters; three
things it leaves out are kept here, in the Lightning checkpoint:

* where the epoch was: ``ResumableLoader`` is a DataLoader that Lightning recognises as
  stateful (``state_dict``/``load_state_dict``). Its state is the shuffling generator as
  it stood when the epoch began plus the batches served since; a resume replays that
  epoch's permutation and skips the served batches. The order is RandomSampler's own
  (one ``randperm`` of the generator per epoch), so an uninterrupted run draws exactly
  what it drew before this loader existed;
* the global random streams (delays, self-conditioning coins, noise, dropout):
  ``RngState`` saves torch's, numpy's and Python's generators with the checkpoint and
  puts them back on resume (the run is re-seeded before it loads the checkpoint);
* the state a LightningModule holds outside its weights (REMAC's cache of base samples)
  is saved by the module's own ``on_save_checkpoint``.

The checkpoint must be taken where the next training step begins: after validation when
the run validates (validation draws random numbers too), else after the training step
(``remac_ft.training.common.make_trainer``). Under DDP, Lightning swaps in its
DistributedSampler and the loader is a plain one: a mid-epoch resume there restarts the
epoch's order (docs/design.md).
"""

from __future__ import annotations

import random

import numpy as np
import torch
from lightning.pytorch.callbacks import Callback
from torch.utils.data import DataLoader, Sampler


class ResumableSampler(Sampler[int]):
    """RandomSampler(replacement=False) with a generator, able to start an epoch at an offset."""

    def __init__(self, n: int, generator: torch.Generator):
        self.n = int(n)
        self.generator = generator
        self.skip = 0  # samples to skip at the start of the next epoch (set by a resume)

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        skip, self.skip = self.skip, 0
        yield from torch.randperm(self.n, generator=self.generator).tolist()[skip:]
        torch.randperm(self.n, generator=self.generator)  # RandomSampler's empty tail draw, kept


class ResumableLoader(DataLoader):
    """A shuffling DataLoader whose position inside an epoch survives a checkpoint."""

    def __init__(self, dataset, batch_size: int, drop_last: bool, seed: int, num_workers: int = 0):
        g = torch.Generator().manual_seed(int(seed))
        super().__init__(dataset, batch_size=batch_size, sampler=ResumableSampler(len(dataset), g),
                         drop_last=drop_last, generator=g, num_workers=num_workers,
                         persistent_workers=num_workers > 0)
        self._epoch_start = g.get_state()
        self._served = 0

    def __iter__(self):
        self._epoch_start = self.generator.get_state()
        self._served = 0
        for batch in super().__iter__():
            self._served += 1
            yield batch

    def state_dict(self) -> dict:
        return {"generator": self._epoch_start.clone(), "served": self._served, "batch_size": self.batch_size}

    def load_state_dict(self, state: dict) -> None:
        if int(state["batch_size"]) != self.batch_size:
            raise ValueError(
                f"cannot resume: the checkpoint's batch size is {state['batch_size']}, this run's is "
                f"{self.batch_size}; resume with the same batch size or start a new run_dir"
            )
        self.generator.set_state(state["generator"])
        self.sampler.skip = int(state["served"]) * self.batch_size


class RngState(Callback):
    """Torch, numpy and Python random states in the checkpoint, restored on resume."""

    def state_dict(self) -> dict:
        name, keys, pos, has_gauss, gauss = np.random.get_state()
        version, internal, gauss_next = random.getstate()
        state = {
            "torch": torch.get_rng_state(),
            "numpy": {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                      "has_gauss": int(has_gauss), "gauss": float(gauss)},
            "python": {"version": version, "internal": list(internal), "gauss_next": gauss_next},
        }
        if torch.cuda.is_available() and torch.cuda.is_initialized():
            state["cuda"] = torch.cuda.get_rng_state_all()
        return state

    def load_state_dict(self, state: dict) -> None:
        torch.set_rng_state(state["torch"])
        n = state["numpy"]
        np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
        p = state["python"]
        random.setstate((p["version"], tuple(p["internal"]), p["gauss_next"]))
        if "cuda" in state and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda"])
