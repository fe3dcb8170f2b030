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

This needs actions that are absolute joint targets in the same units as the state's
proprioception (ALOHA's 14-D qpos and 14-D action). Kinetix's actions are motor commands:
there the future state needs a simulator roll-forward (privileged information), which is
not built; the config check refuses it.
"""

from __future__ import annotations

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


def offset_batch(batch: dict, o: torch.Tensor, stats: dict, chunk_size: int) -> dict:
    """The training batch at offsets ``o`` (B,): ``batch["actions_long"]`` (B, o_max + P, D)
    holds the actions t..t+o_max+P-1 (``is_pad_long`` marks those past the episode end)."""
    b = len(o)
    rows = torch.arange(b, device=o.device)[:, None]
    cols = o[:, None] + torch.arange(chunk_size, device=o.device)[None, :]
    out = dict(batch)
    out["actions"] = batch["actions_long"][rows, cols]
    out["is_pad"] = batch["is_pad_long"][rows, cols]
    prev = batch["actions_long"][torch.arange(b, device=o.device), (o - 1).clamp(min=0)]
    d = prev.shape[-1]
    state = batch["state"].clone()
    shifted = o > 0
    state[shifted, :d] = action_as_state(prev[shifted], stats)
    out["state"] = state
    return out
