"""Deliberately broken versions of REMAC's core, as a pytest plugin (issue 33; not CI).

Each break replaces one core behaviour with the plausible wrong version a reviewer would
try; the guard tests must then fail. Select one with the environment variable
``REMAC_BREAK`` and load the plugin with ``-p benchmarks.core_breaks``:

    REMAC_BREAK=hold_paste python -m pytest -q -p benchmarks.core_breaks tests/test_core_guards.py

``benchmarks/check_breaks.py`` runs every break against the tests that claim it and
reports which ones failed (each must). Nothing here is imported by the product.
"""

from __future__ import annotations

import contextlib
import functools
import os

import torch


def _resume_off():
    """Every run restarts from step 0 (resume=true ignored)."""
    from remac_ft.remac import fit
    from remac_ft.training import common, pretrain

    for mod in (common, fit, pretrain):
        mod.resume_path = lambda cfg, ckpt_dir: None


def _hold_paste():
    """Sample without the prefix, then paste rows < d in afterwards (not eq. 7)."""
    from remac_ft.policies.denoiser import DenoiserPolicy
    from remac_ft.policies.diffusion import DiffusionPolicy
    from remac_ft.policies.flow import FlowPolicy

    for cls in (FlowPolicy, DiffusionPolicy):
        real = cls.predict_chunk

        @functools.wraps(real)
        def predict_chunk(self, obs, prefix=None, delay=0, *, method="hold", _real=real, **kw):
            if method != "hold" or prefix is None:
                return _real(self, obs, prefix, delay, method=method, **kw)
            kw.pop("init", None)
            out = _real(self, obs, None, 0, method="none", **kw)
            b = out.shape[0]
            mask = DenoiserPolicy._token_mask(torch.as_tensor(delay).expand(b) if not torch.is_tensor(delay)
                                              or delay.dim() == 0 else delay, self.chunk_size, out)
            return torch.where(mask[..., None].bool(), out, prefix)

        cls.predict_chunk = predict_chunk


def _progress_zero():
    """No annealing: the module always believes it is at step 0."""
    from remac_ft.remac.module import RemacModule

    RemacModule.progress = lambda self: 0.0


def _cache_positions():
    """The A~ cache written and read at batch positions instead of dataset indices."""
    from remac_ft.remac.module import RemacModule

    real = RemacModule.base_samples

    def base_samples(self, obs, index):
        return real(self, obs, None if index is None else torch.arange(len(index)))

    RemacModule.base_samples = base_samples


def _bid_unscaled():
    """BID's cost measured in raw action units (the scale dropped)."""
    from remac_ft.execution import strategies

    real = strategies.bid_costs
    strategies.bid_costs = lambda samples, prefix, overlap, rho, scale=None: real(samples, prefix, overlap, rho)


def _delta_fresh_noise():
    """The frozen base's pass of the Delta term draws fresh noise instead of replaying x."""
    from remac_ft.policies.flow import FlowPolicy

    real = FlowPolicy.training_terms

    def training_terms(self, obs, actions, *, noise=None, **kw):
        if noise is not None and not torch.is_grad_enabled():  # the frozen pass runs under no_grad
            noise = None
        return real(self, obs, actions, noise=noise, **kw)

    FlowPolicy.training_terms = training_terms


def _delta_adapter_on():
    """The "frozen base" leaves the adapter on (eval + no_grad only)."""
    from remac_ft.remac.module import RemacModule

    @contextlib.contextmanager
    def frozen_base(self):
        was = self.policy.training
        self.policy.eval()
        try:
            with torch.no_grad():
                yield self.policy
        finally:
            self.policy.train(was)

    RemacModule.frozen_base = frozen_base


BREAKS = {
    "resume_off": _resume_off,
    "hold_paste": _hold_paste,
    "progress_zero": _progress_zero,
    "cache_positions": _cache_positions,
    "bid_unscaled": _bid_unscaled,
    "delta_fresh_noise": _delta_fresh_noise,
    "delta_adapter_on": _delta_adapter_on,
}


def pytest_configure(config):
    name = os.environ.get("REMAC_BREAK", "")
    if not name:
        return
    if name not in BREAKS:
        raise SystemExit(f"unknown REMAC_BREAK={name!r}; valid: {', '.join(BREAKS)}")
    BREAKS[name]()
