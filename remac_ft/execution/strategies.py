"""Execution strategies: how a chunk is obtained at a query, and how chunks become actions.

Every method of SPEC section 5 is one small object behind the same interface, so the
executor (``remac_ft.execution.executor``) runs all of them on one harness:

* ``propose(obs, prefix, delays, horizon)`` -> (B, P, D) raw chunks for the querying
  episodes, in ONE batched policy call (BID: the N candidates of every episode in that
  one call; RTC only splits the batch when the per-episode delay estimates differ,
  because its guidance weights are one (P,) vector per call).
* ``schedule``: ``"async"`` (query every h steps, execute through the delay) or ``"sync"``
  (hold the last action during the delay, then execute entries 0..h-1).
* ``ensemble``: ``True`` for temporal ensembling (every step averages all arrived chunks
  covering it) instead of executing the latest chunk.

``make_strategy(name, base, remac, ...)`` builds one by name. A method that cannot apply to
a policy raises ``NotApplicable`` (BID on a deterministic policy, RTC on one without
guided sampling); one that needs a policy the run lacks raises ``MissingPolicy``. Each
method runs on one of the run's policies: the base, the REMAC finetune or the
training-time RTC finetune (``ttrtc``).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch

from remac_ft.policies.runner import PolicyRunner
from remac_ft.vlash.offsets import committed_state_np, proprio_dims


class NotApplicable(Exception):
    """The method is meaningless for this policy class (reported, never silently skipped)."""


class MissingPolicy(ValueError):
    """The method needs a policy (base or REMAC) that the run does not have."""


def rtc_weights(chunk_size: int, horizon: int, delay: int) -> np.ndarray:
    """RTC's soft guidance weights W (P,): 1 for i < d, c_i (e^c_i - 1)/(e - 1) with
    c_i = (P - h - i)/(P - h - d + 1) for d <= i < P - h, 0 after (Black et al. 2025)."""
    p, h, d = int(chunk_size), int(horizon), int(delay)
    if not 0 <= d <= p - h:
        raise ValueError(f"RTC needs 0 <= d <= P - h, got d={d}, P={p}, h={h}")
    w = np.zeros(p, dtype=np.float32)
    w[:d] = 1.0
    i = np.arange(d, p - h)
    c = (p - h - i) / (p - h - d + 1)
    w[d:p - h] = c * np.expm1(c) / (math.e - 1)
    return w


def bid_costs(samples: np.ndarray, prefix: np.ndarray, overlap: int, rho: float,
              scale: np.ndarray | None = None) -> np.ndarray:
    """BID's backward cost (B, N): sum_{i < overlap} rho^i ||a_i - prev_{h+i}||.

    ``samples`` (B, N, P, D); ``prefix`` (B, P, D) holds prev_{h+i} in row i. ``scale``
    (D,) divides the difference (the action std: the distance is measured in the policy's
    normalized units, so no joint dominates by its range)."""
    diff = samples[:, :, :overlap] - prefix[:, None, :overlap]
    if scale is not None:
        diff = diff / scale
    dist = np.linalg.norm(diff, axis=-1)
    return (dist * rho ** np.arange(overlap)).sum(-1)


class Strategy:
    """Latest-chunk async execution with one sampling method of the policy.

    ``method`` is the policy's: "none" (ignore the prefix: naive async), "hold"
    (prefix-preserved sampling, REMAC) or "rtc" (guided inpainting).

    ``min_delay`` (``eval.min_delay``): a query with a prefix is told at least this delay
    (at most the P - horizon rows it holds). The executor still splices the chunk at the
    measured delay d; its rows d .. min_delay - 1 are the held prefix, the actions the robot
    was executing, so an early reply runs as if it came at min_delay. For a finetune that
    plans well only with more of its prefix held (docs/design.md: the official preset, whose
    released start leaves the overlap's free rows on the old plan; P - 1 holds them all)."""

    schedule = "async"
    ensemble = False

    def __init__(self, name: str, runner: PolicyRunner, method: str = "none", *,
                 num_steps: int | None = None, init: str = "prefix", rtc_beta: float = 5.0, min_delay: int = 0):
        self.name = name
        self.runner = runner
        self.method = method
        self.num_steps = num_steps
        self.init = init
        self.rtc_beta = float(rtc_beta)
        if isinstance(min_delay, bool) or int(min_delay) != min_delay or min_delay < 0:
            raise ValueError(f"min_delay is the smallest delay a query is told (ticks): an integer >= 0, "
                             f"got {min_delay!r}")
        self.min_delay = int(min_delay)
        self.generator: torch.Generator | None = None
        if method not in runner.policy.supported_methods:
            kind = runner.policy.policy_type or type(runner.policy).__name__
            raise NotApplicable(
                f"{name} is not applicable to the {kind} policy: it needs predict_chunk method "
                f"{method!r} (supported: {', '.join(runner.policy.supported_methods)})"
            )

    @property
    def chunk_size(self) -> int:
        return self.runner.chunk_size

    def reset(self, seed: int) -> None:
        """Seed the policy's sampling noise for the next batch of episodes."""
        self.generator = torch.Generator(device=self.runner.device).manual_seed(int(seed))

    def propose(self, obs: dict, prefix: np.ndarray | None, delays: np.ndarray, horizon: int) -> np.ndarray:
        return self._sample(obs, prefix, delays, horizon)

    def _sample(self, obs, prefix, delays, horizon) -> np.ndarray:
        kw = {"method": self.method, "num_steps": self.num_steps, "init": self.init,
              "generator": self.generator}
        if prefix is None or self.method == "none":
            return self.runner.predict(obs, None, 0, **kw)
        delays = np.asarray(delays, dtype=np.int64)
        if self.min_delay:  # the floor, within the rows the prefix holds (the class docstring)
            delays = np.maximum(delays, min(self.min_delay, self.chunk_size - int(horizon)))
        state_input = getattr(self.runner.policy, "state_input", "measured")
        if state_input != "measured":  # a finetune trained on the committed prefix's end state
            obs = {**obs, "state": committed_state_np(obs["state"], prefix, delays, state_input)}
        plen = self.chunk_size - int(horizon)
        if self.method != "rtc":
            return self.runner.predict(obs, prefix, self._delay_arg(delays), prefix_len=plen, **kw)
        out = None
        for d in np.unique(delays):
            sel = np.flatnonzero(delays == d)
            w = torch.as_tensor(rtc_weights(self.chunk_size, horizon, int(d)), device=self.runner.device)
            part = self.runner.predict(_take(obs, sel), prefix[sel], int(d), prefix_len=plen,
                                       rtc_weights=w, rtc_beta=self.rtc_beta, **kw)
            if out is None:
                out = np.empty((len(delays),) + part.shape[1:], dtype=part.dtype)
            out[sel] = part
        return out

    def _delay_arg(self, delays: np.ndarray):
        if np.all(delays == delays[0]):
            return int(delays[0])
        return torch.as_tensor(delays, dtype=torch.long, device=self.runner.device)


class SyncStrategy(Strategy):
    """Synchronous inference: query, hold the last commanded action for d steps, execute 0..h-1."""

    schedule = "sync"


class TemporalEnsemble(Strategy):
    """ACT's temporal ensembling: each step averages all arrived chunks covering it with
    weights exp(-m i), i = 0 the oldest (ACT's convention: the oldest weighs most)."""

    ensemble = True

    def __init__(self, name, runner, method="none", *, te_m: float = 0.01, **kw):
        super().__init__(name, runner, method, **kw)
        self.te_m = float(te_m)


class BidirectionalDecoding(Strategy):
    """BID (backward coherence only): N candidates per query in one batched call, keep the
    one closest to the previous chunk's unexecuted actions (rho-discounted)."""

    def __init__(self, name, runner, method="none", *, samples: int = 16, rho: float = 0.9, **kw):
        super().__init__(name, runner, method, **kw)
        if not getattr(runner.policy, "stochastic", True):
            kind = runner.policy.policy_type or type(runner.policy).__name__
            raise NotApplicable(
                f"{name} is not applicable to the {kind} policy: it is deterministic "
                f"(stochastic = False), so all {samples} candidates would be the same chunk"
            )
        self.samples = int(samples)
        self.rho = float(rho)
        self.scale = runner.norm.stats["action_std"].cpu().numpy()
        self.last_costs: np.ndarray | None = None

    def propose(self, obs, prefix, delays, horizon):
        if prefix is None:  # first chunk: nothing to be coherent with
            return self._sample(obs, None, delays, horizon)
        n, b = self.samples, len(prefix)
        rep = {k: np.repeat(np.asarray(v), n, axis=0) for k, v in obs.items()}
        cand = self._sample(rep, np.repeat(prefix, n, axis=0), np.repeat(delays, n), horizon)
        cand = cand.reshape(b, n, *cand.shape[1:])
        costs = bid_costs(cand, prefix, self.chunk_size - int(horizon), self.rho, self.scale)
        self.last_costs = costs
        return cand[np.arange(b), costs.argmin(1)]


class CorrectedStrategy(Strategy):
    """A2C2 (``remac_ft.a2c2``): another method's chunks, every executed action corrected by a
    small head from the latest observation. The executor calls ``correct`` once per step for
    the episodes executing an action, with each action's position in its chunk (entry j of
    the chunk planned at t_k is executed at t_k + j: the d stale actions of the previous
    chunk carry their indices h..h+d-1, shifted past the new chunk's start by the staleness)."""

    def __init__(self, name: str, inner: Strategy, head):
        self.name, self.inner, self.head = name, inner, head
        self.runner, self.method = inner.runner, inner.method
        self.schedule, self.ensemble = inner.schedule, inner.ensemble
        if head.chunk_size != inner.chunk_size:
            raise ValueError(f"{name}: the A2C2 head was trained on {head.chunk_size}-step chunks, "
                             f"the policy makes {inner.chunk_size}-step ones; retrain it (remac.method=a2c2)")

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)

    def propose(self, obs, prefix, delays, horizon):
        return self.inner.propose(obs, prefix, delays, horizon)

    def correct(self, obs: dict, actions: np.ndarray, index: np.ndarray) -> np.ndarray:
        return self.head.correct(obs, actions, index)


class VlashStrategy(Strategy):
    """VLASH (``remac_ft.vlash``): the finetune plans from the state the robot will be in when
    the chunk starts (qpos := the last committed action, prefix row d - 1; with the finetune's
    remac.vlash_state=delta, qpos + prefix row d - 1 - prefix row 0); its chunk is meant
    for steps t_k + d onwards, so it is shifted right by the estimated delay d (rows < d keep
    the prefix; they are never executed from this chunk)."""

    def __init__(self, name, runner, method="none", *, base: PolicyRunner | None = None, vlash_from: int = 0, **kw):
        super().__init__(name, runner, method, **kw)
        sm = runner.policy.shape_meta
        try:
            proprio_dims(sm.state_dim, sm.action_dim)
        except ValueError as ex:
            raise NotApplicable(f"{name} is not applicable to this policy: {ex}") from None
        # the finetune's remac.vlash_state, set on the policy when the run is loaded (remac_ft.runs)
        self.state_input = getattr(runner.policy, "vlash_state", "action")
        # eval.vlash_from (remac-ft's gate): queries with d < vlash_from are answered by the base's
        # naive chunk (the adapter off), where VLASH's input fails (docs/design.md)
        self.vlash_from = int(vlash_from)
        if self.vlash_from < 0:
            raise ValueError(f"eval.vlash_from is the smallest delay the VLASH finetune plans for: >= 0, got {vlash_from}")
        if self.vlash_from > 0 and base is None:
            raise MissingPolicy(f"{name} with eval.vlash_from={self.vlash_from} answers delays below it with the "
                                "base policy, which the run lacks")
        self.base = Strategy(f"{name}:base", base, "none", **kw) if self.vlash_from > 0 else None

    def reset(self, seed: int) -> None:
        super().reset(seed)
        if self.base is not None:
            self.base.reset(seed)

    def propose(self, obs, prefix, delays, horizon):
        delays = np.broadcast_to(np.asarray(delays, dtype=np.int64), (len(obs["state"]),))
        if self.base is None:  # no gate: VLASH's finetune answers every query
            return self._vlash(obs, prefix, delays, horizon)
        # the first chunk (no prefix) is d = 0: below any gate
        gated = np.ones(len(delays), dtype=bool) if prefix is None else delays < self.vlash_from
        if not gated.any():
            return self._vlash(obs, prefix, delays, horizon)
        out = None  # below the gate: the base's chunk, as naive async executes it
        for sel, part in ((np.flatnonzero(gated), True), (np.flatnonzero(~gated), False)):
            if not len(sel):
                continue
            sub = _take(obs, sel)
            chunk = (self.base.propose(sub, None, delays[sel], horizon) if part else
                     self._vlash(sub, prefix[sel], delays[sel], horizon))
            if out is None:
                out = np.empty((len(delays),) + chunk.shape[1:], dtype=np.float32)
            out[sel] = chunk
        return out

    def _vlash(self, obs, prefix, delays, horizon):
        if prefix is None:
            return self._sample(obs, None, delays, horizon)
        delays = np.asarray(delays, dtype=np.int64)
        p = self.chunk_size
        out = np.array(prefix, dtype=np.float32, copy=True)
        for d in np.unique(delays):
            sel = np.flatnonzero(delays == d)
            sub = _take(obs, sel)
            # VLASH's qpos := the last committed action (delta: the measured qpos moved by the
            # committed displacement); d = 0 keeps the measured state
            sub["state"] = committed_state_np(sub["state"], prefix[sel], delays[sel], self.state_input)
            chunk = self._sample(sub, None, delays[sel], horizon)
            out[sel, d:] = chunk[:, : p - d]
        return out


def _take(obs: dict, idx) -> dict:
    return {k: np.asarray(v)[idx] for k, v in obs.items()}


# name -> (which policy, class, predict_chunk method)
STRATEGIES: dict[str, tuple[str, type[Strategy], str]] = {
    "sync": ("base", SyncStrategy, "none"),
    "naive": ("base", Strategy, "none"),
    "te": ("base", TemporalEnsemble, "none"),
    "bid": ("base", BidirectionalDecoding, "none"),
    "rtc": ("base", Strategy, "rtc"),
    "remac": ("remac", Strategy, "hold"),
    "remac+rtc": ("remac", Strategy, "rtc"),
    "remac+bid": ("remac", BidirectionalDecoding, "hold"),
    # the finetuned policy sampled as naive async does (prefix ignored): how the paper's
    # "+LoRA" baseline is evaluated, and REMAC's weights without prefix-preserved sampling
    "remac+naive": ("remac", Strategy, "none"),
    # training-time RTC (SPEC section 9): its own finetune (RUN/ttrtc), sampled with the
    # prefix held; the held rows carry the clean time because its policy says so
    "ttrtc": ("ttrtc", Strategy, "hold"),
    # VLASH (remac_ft.vlash): its own finetune (RUN/vlash), queried from the future state
    "vlash": ("vlash", VlashStrategy, "none"),
}
# A2C2 (remac_ft.a2c2): method -> the method whose chunks its head corrects per executed action
A2C2_METHODS = {"a2c2": "naive", "remac+a2c2": "remac", "ttrtc+a2c2": "ttrtc"}
ROLE_NAMES = {"base": "base", "remac": "REMAC", "ttrtc": "training-time RTC (remac.method=ttrtc)",
              "vlash": "VLASH (remac.method=vlash)"}
# methods whose definition fixes the start of prefix-held sampling (SPEC section 9: the
# rows after the held prefix integrate from noise), whatever sampling.init says
FIXED_INIT = {"ttrtc": "noise"}


def strategy_policy(name: str) -> str:
    """Which policy a method runs on: "base", "remac", "ttrtc" or "vlash"."""
    name = A2C2_METHODS.get(name, name)
    if name not in STRATEGIES:
        raise ValueError(f"unknown method {name!r}; valid methods: {', '.join([*STRATEGIES, *A2C2_METHODS])}")
    return STRATEGIES[name][0]


def make_strategy(name: str, base: PolicyRunner | None = None, remac: PolicyRunner | None = None, *,
                  ttrtc: PolicyRunner | None = None, num_steps: int | None = None, init: str = "prefix", te_m: float = 0.01,
                  bid_samples: int = 16, bid_rho: float = 0.9, rtc_beta: float = 5.0,
                  heads: dict | None = None, vlash: PolicyRunner | None = None, vlash_from: int = 0,
                  min_delay: int = 0) -> Strategy:
    """``heads``: the run's A2C2 heads by the policy they correct ("base", "remac", "ttrtc")."""
    if name in A2C2_METHODS:
        inner_name = A2C2_METHODS[name]
        inner = make_strategy(inner_name, base, remac, ttrtc=ttrtc, num_steps=num_steps, init=init,
                              rtc_beta=rtc_beta, min_delay=min_delay)
        role = strategy_policy(inner_name)
        head = (heads or {}).get(role)
        if head is None:
            from remac_ft.a2c2.store import train_hint

            raise MissingPolicy(f"method {name!r} needs an A2C2 head trained on the {ROLE_NAMES[role]} policy: "
                                f"train one with {train_hint(role)}")
        return CorrectedStrategy(name, inner, head)
    role = strategy_policy(name)
    _, cls, method = STRATEGIES[name]
    runner = {"base": base, "remac": remac, "ttrtc": ttrtc, "vlash": vlash}[role]
    if runner is None:
        raise MissingPolicy(f"method {name!r} needs a {ROLE_NAMES[role]} policy")
    kw = {"num_steps": num_steps, "init": FIXED_INIT.get(name, init), "rtc_beta": rtc_beta, "min_delay": min_delay}
    if cls is TemporalEnsemble:
        kw["te_m"] = te_m
    if cls is VlashStrategy:
        kw.update(base=base, vlash_from=vlash_from)
    if cls is BidirectionalDecoding:
        kw.update(samples=bid_samples, rho=bid_rho)
        if method == "hold" and init == "prefix":
            # A^0 = A_p leaves no noise in the sampler: all N candidates are one chunk
            warnings.warn(f"{name} with sampling.init=prefix draws {bid_samples} identical candidates "
                          "(prefix-initialized sampling is deterministic); use sampling.init=noise "
                          "for BID to have a choice", stacklevel=2)
    return cls(name, runner, method, **kw)
