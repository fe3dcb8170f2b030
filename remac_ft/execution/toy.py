"""A toy policy and a clock environment that make the execution protocol visible.

``ClockPolicy`` returns, for an observation whose first state entry is t, the chunk whose
entry j is ``clock * (100 t + j)`` in every action dimension (plus optional seeded noise),
and records every call (what it saw, the prefix, the delay, the method). On ``ClockEnv``
(state = the current step) the executed action therefore names the query time and the
chunk entry behind it, which is what the executor tests check step by step. With
``clock=0`` it is a constant policy (the action mean) for quick runs on the real task.
Used by the tests and the benchmarks; no training involved.
"""

from __future__ import annotations

import numpy as np
import torch

from remac_ft.policies.base import ChunkPolicy, PolicyConfig, ShapeMeta


class ClockPolicy(ChunkPolicy):
    policy_type = "toy_clock"
    supported_methods = ("none", "hold", "rtc")

    def __init__(self, chunk_size: int = 8, state_dim: int = 1, action_dim: int = 2, *,
                 clock: float = 1.0, noise: float = 0.0, methods: tuple[str, ...] | None = None,
                 latency_s: float = 0.0):
        super().__init__(PolicyConfig(chunk_size=chunk_size), ShapeMeta(state_dim, action_dim))
        self.clock = float(clock)
        self.noise = float(noise)
        self.stochastic = noise > 0
        self.latency_s = float(latency_s)
        if methods is not None:
            self.supported_methods = tuple(methods)
        self.calls: list[dict] = []
        self.fail = False

    def predict_chunk(self, obs, prefix=None, delay=0, *, method="hold", generator=None, **kw):
        if self.fail:
            raise RuntimeError("ClockPolicy asked to fail")
        if self.latency_s:
            import time

            time.sleep(self.latency_s)
        s = obs["state"][:, 0]
        b, p, d = s.shape[0], self.chunk_size, self.action_dim
        j = torch.arange(p, dtype=torch.float32)
        out = self.clock * (100 * s[:, None] + j[None, :])[:, :, None].expand(b, p, d).clone()
        if self.noise:
            out = out + self.noise * torch.randn(b, p, d, generator=generator)
        self.calls.append({
            "t": s.tolist(), "prefix": None if prefix is None else prefix.clone(),
            "delay": delay.clone() if torch.is_tensor(delay) else delay, "method": method,
            "out": out.clone(), **kw,
        })
        return out


def identity_stats(state_dim: int, action_dim: int, action_mean=None) -> dict:
    mean = torch.zeros(action_dim) if action_mean is None else torch.as_tensor(action_mean, dtype=torch.float32)
    return {"state_mean": torch.zeros(state_dim), "state_std": torch.ones(state_dim),
            "action_mean": mean, "action_std": torch.ones(action_dim)}


class ClockEnv:
    """A vector-env stand-in whose state is the current step; records executed actions."""

    def __init__(self):
        self.executed: np.ndarray | None = None
        self.displaced: list = []

    def reset(self, seeds):
        self.n, self.t, self.steps = len(seeds), 0, []
        return {"state": np.zeros((self.n, 1), dtype=np.float32)}

    def step(self, actions, mask=None):
        self.steps.append((np.array(actions, dtype=np.float64), None if mask is None else np.array(mask)))
        self.t += 1
        return ({"state": np.full((self.n, 1), self.t, dtype=np.float32)},
                np.zeros(self.n), np.zeros(self.n, dtype=bool))

    def displace(self, i, offset):
        self.displaced.append((self.t, i, tuple(offset)))

    @property
    def actions(self) -> np.ndarray:
        """(T, n, D) executed actions."""
        return np.stack([a for a, _ in self.steps])


class TickRobot:
    """A robot for the real-time and networked loops (``Robot`` of ``execution/realtime``):
    its state is the number of actions received so far, and it records every action."""

    def __init__(self):
        self.sent = []

    def get_observation(self):
        return {"state": np.array([len(self.sent)], dtype=np.float32)}

    def send_action(self, a):
        self.sent.append(np.array(a))
