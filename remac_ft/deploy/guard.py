"""Value bounds of ``remac-ft serve``: what an observation may hold, and what a chunk may be.

Why: ``wire.decode`` proves that an array is well-formed and finite, not that it is sane.
A finite but extreme input (every state value 3e38) overflows inside the model, and the
chunk that comes out held NaN and Inf, sent with status OK to a robot. So both edges are
checked against the policy's *training statistics* (the ``Normalizer`` saved with the
weights), in its normalized units z = (x - mean) / std:

* an input (the state, the prefix rows the strategy uses) with any |z| above
  ``max_input_z`` (default 1e4 standard deviations: no sensor reading is that, a unit or
  overflow bug is) is refused before the model sees it;
* a chunk with any value that is not finite, or (with ``max_action_z``, default 100
  standard deviations from the training mean) outside mean +- max_action_z * std, is never
  sent. The finiteness check cannot be turned off; ``None`` disables either bound.

The checks compute in float64, so a 3e38 value divided by a floored std cannot overflow
into a value that slips through.
"""

from __future__ import annotations

import math

import numpy as np

from remac_ft.deploy.wire import WireError

DEFAULT_MAX_INPUT_Z = 1e4
DEFAULT_MAX_ACTION_Z = 100.0


class ValueRefused(WireError):
    """A well-formed input outside the policy's bound (the robot may retry with the next
    observation, unlike a malformed request)."""


def _as_f64(t) -> np.ndarray:
    return np.asarray(t.detach().cpu().numpy() if hasattr(t, "detach") else t, dtype=np.float64)


def _bound(name: str, value) -> float | None:
    if value is None:
        return None
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name}={value!r} must be a finite number > 0 (or None to disable that bound)")
    return v


class Bounds:
    """The input and output checks of one served policy (``stats``: its ``Normalizer.stats``)."""

    def __init__(self, stats: dict, max_input_z: float | None = DEFAULT_MAX_INPUT_Z,
                 max_action_z: float | None = DEFAULT_MAX_ACTION_Z):
        self.state_mean, self.state_std = _as_f64(stats["state_mean"]), _as_f64(stats["state_std"])
        self.action_mean, self.action_std = _as_f64(stats["action_mean"]), _as_f64(stats["action_std"])
        self.max_input_z = _bound("max_input_z", max_input_z)
        self.max_action_z = _bound("max_action_z", max_action_z)

    @staticmethod
    def _over(x: np.ndarray, mean: np.ndarray, std: np.ndarray, bound: float) -> tuple[float, tuple] | None:
        """The largest |z| of ``x`` and where, when it exceeds ``bound`` (else None: the fast path)."""
        z = np.abs((np.asarray(x, dtype=np.float64) - mean) / std)
        if z.size == 0 or z.max() <= bound:  # NaN compares False: refused
            return None
        i = np.unravel_index(int(np.argmax(z)), z.shape)
        return float(z[i]), tuple(int(k) for k in i)

    def check_input(self, field: str, x: np.ndarray, kind: str = "state") -> None:
        """Refuse ``x`` (raw units) when some entry is more than ``max_input_z`` training
        standard deviations from the training mean."""
        if self.max_input_z is None:
            return
        mean, std = (self.state_mean, self.state_std) if kind == "state" else (self.action_mean, self.action_std)
        over = self._over(x, mean, std, self.max_input_z)
        if over is not None:
            z, at = over
            raise ValueRefused(f"{field}: entry {at} = {float(np.asarray(x)[at]):.3g} is {z:.3g} training standard "
                               f"deviations from the mean (the bound is {self.max_input_z:g}, max_input_z=): "
                               "a unit or sensor fault? not computed; send the next observation")

    def chunk_problem(self, chunk: np.ndarray) -> str | None:
        """Why ``chunk`` (raw units) must not be sent, or None when it may."""
        finite = np.isfinite(chunk)
        if not finite.all():
            return f"the policy's chunk holds {int(finite.size - finite.sum())} NaN or infinite values of {finite.size}"
        if self.max_action_z is None:
            return None
        over = self._over(chunk, self.action_mean, self.action_std, self.max_action_z)
        if over is not None:
            z, at = over
            return (f"the policy's chunk entry {at} = {float(chunk[at]):.3g} is {z:.3g} training standard deviations "
                    f"from the mean action (the bound is {self.max_action_z:g}, max_action_z=)")
        return None
