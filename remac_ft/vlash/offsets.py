"""VLASH's offset: plan from the state the robot *will* be in once the committed actions ran.

Training: draw o ~ U{0..o_max} per example; the target chunk starts at t + o, and the
proprioceptive part of the state input (ALOHA: qpos, the first 14 entries of every state
layout) is replaced by the action at t + o - 1 (an absolute joint target: where the robot
is commanded to be when the chunk starts); o = 0 keeps the observed state. The rest of the
observation (velocities, object pose, images) stays the one at t: that is what a query sees.
Inference with delay d: the state input's qpos is the last action committed before the new
chunk (entry d - 1 of the prefix), the policy's chunk is meant for steps t + d onwards, and
the executor's chunk (entry j for step t + j) is that chunk shifted right by d (its first d
rows are the prefix: they are never executed from this chunk).

``remac.vlash_state=delta`` (remac-ft's, not VLASH's) keeps the measured joint position in the
input and moves it by what the committed actions command: qpos_t + (a_{t+o-1} - a_t) in
training, qpos_t + (prefix[d-1] - prefix[0]) at inference. VLASH's input replaces the measured
position by a commanded one, so the policy stops seeing where the arm actually is (the
tracking error); with a short h it replans every few ticks from its own commands and drifts
(flow variant, validation: 0.57 at h = d = 1 against naive's 0.88), and at o = 0, the 1 in
o_max + 1 examples that keep the measured position, it meets an input whose meaning the
others changed (0.64 at d = 0). The delta input is the measured position at o <= 1, so the
small-delay cells see what the base saw, and the predicted future position beyond.

``remac.method=ttrtc remac.state_input=committed|delta`` (remac-ft's stack of the two) uses
the same input in training-time RTC: the chunk starts at t, its first d rows are the held
committed prefix (clean), and for d > 0 the state input is the one the prefix ends in
(``future_state`` in training, ``committed_state_np`` at inference). Unlike VLASH's input
the policy knows d (the clean-time rows), so it can tell a measured qpos (d = 0) from a
commanded one.

This needs actions that are absolute joint targets in the same units as the state's
proprioception (ALOHA's 14-D qpos and 14-D action). Kinetix's actions are motor commands:
there the future state needs a simulator roll-forward (privileged information), which is
not built; the config check refuses it.
"""

from __future__ import annotations

import numpy as np
import torch


def proprio_dims(state_dim: int, action_dim: int) -> int:
    """How many leading state entries the action replaces (all layouts start with qpos)."""
    if state_dim < action_dim:
        raise ValueError(f"VLASH needs the state to start with the {action_dim}-D joint position the actions "
                         f"command; this state has only {state_dim} entries")
    return int(action_dim)


def action_as_state(action: torch.Tensor, stats: dict) -> torch.Tensor:
    """A normalized action (.., D) -> the normalized qpos it commands (.., D)."""
    d = action.shape[-1]
    raw = action * stats["action_std"] + stats["action_mean"]
    return (raw - stats["state_mean"][:d]) / stats["state_std"][:d]


def future_state(state: torch.Tensor, last: torch.Tensor, first: torch.Tensor, shifted: torch.Tensor,
                 stats: dict, mode: str) -> torch.Tensor:
    """The normalized state input (B, S) of chunks planned from the committed actions' end:
    rows where ``shifted`` (B,) get qpos := ``last`` ("action"/"committed") or qpos moved by
    ``last - first`` ("delta"); ``last``/``first`` (B, D) are normalized actions."""
    d = last.shape[-1]
    st = state.clone()
    if mode == "delta":  # normalized: (raw last - raw first) / state_std
        moved = (last - first) * stats["action_std"] / stats["state_std"][:d]
        st[shifted, :d] = st[shifted, :d] + moved[shifted]
    elif mode in ("action", "committed"):
        st[shifted, :d] = action_as_state(last[shifted], stats)
    else:
        raise ValueError(f"the future-state input must be action (committed) or delta, got {mode!r}")
    return st


def committed_state_np(state, prefix, delays, mode: str):
    """Inference, raw units: the state (B, S) of queries whose held prefix (B, P, D) has
    ``delays`` (B,) committed rows; rows with d = 0 keep the measured state."""
    delays = np.asarray(delays, dtype=np.int64).reshape(-1)
    if len(delays) == 1 and len(state) > 1:
        delays = np.repeat(delays, len(state))
    st = np.array(state, dtype=np.float32, copy=True)
    k = proprio_dims(st.shape[1], prefix.shape[-1])
    rows = np.flatnonzero(delays > 0)
    if len(rows):
        last = prefix[rows, delays[rows] - 1]
        if mode == "delta":
            st[rows, :k] += last - prefix[rows, 0]
        elif mode in ("action", "committed"):
            st[rows, :k] = last
        else:
            raise ValueError(f"the future-state input must be committed or delta, got {mode!r}")
    return st


def offset_batch(batch: dict, o: torch.Tensor, stats: dict, chunk_size: int, state: str = "action") -> dict:
    """The training batch at offsets ``o`` (B,): ``batch["actions_long"]`` (B, o_max + P, D)
    holds the actions t..t+o_max+P-1 (``is_pad_long`` marks those past the episode end);
    ``state``: "action" (qpos := a_{t+o-1}) or "delta" (qpos += a_{t+o-1} - a_t)."""
    b = len(o)
    rows = torch.arange(b, device=o.device)[:, None]
    cols = o[:, None] + torch.arange(chunk_size, device=o.device)[None, :]
    out = dict(batch)
    out["actions"] = batch["actions_long"][rows, cols]
    out["is_pad"] = batch["is_pad_long"][rows, cols]
    prev = batch["actions_long"][torch.arange(b, device=o.device), (o - 1).clamp(min=0)]
    if state not in ("action", "delta"):
        raise ValueError(f"remac.vlash_state must be action or delta, got {state!r}")
    out["state"] = future_state(batch["state"], prev, batch["actions_long"][:, 0], o > 0, stats, state)
    return out
