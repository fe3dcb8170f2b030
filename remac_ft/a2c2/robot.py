"""The A2C2 head on the robot side of ``remac-ft serve`` (``remac-ft robot method=a2c2 ckpt=RUN``).

The head corrects every tick's action from that tick's observation, so it runs in the
robot's control loop, not in the server: a server-side head would put a network round trip
on every tick. The server sends the chunks of the method the head corrects (``a2c2`` ->
``naive``, ``remac+a2c2`` -> ``remac``, ``ttrtc+a2c2`` -> ``ttrtc``); the robot loads the
head from the run (``RUN/a2c2/<policy>/``) and refuses a server whose policy is not the one
the head was trained on: the handshake's fingerprint must be the head's
``policy_fingerprint`` (both are ``checkpoint.weights_fingerprint`` of the policy's weights,
the merged ones for a finetune). Only the head is read here (safetensors + JSON); the
policy's weights stay on the server.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from remac_ft.a2c2.runner import HeadRunner
from remac_ft.a2c2.store import head_dir, is_head_dir, load_head, train_hint
from remac_ft.checkpoint import CheckpointError
from remac_ft.deploy.guard import DEFAULT_MAX_ACTION_Z, Bounds
from remac_ft.execution.strategies import A2C2_METHODS, strategy_policy


class RobotHead:
    """A loaded head and what it must meet on the server: ``serves`` (the method whose chunks
    it corrects) and ``fingerprint`` (the policy it was trained on)."""

    def __init__(self, method: str, runner: HeadRunner, fingerprint: str, path: Path,
                 max_action_z: float | None = None):
        self.method, self.runner, self.fingerprint, self.path = method, runner, fingerprint, Path(path)
        self.max_action_z = max_action_z  # None: only the tick loop's finiteness check
        # the server's bound on chunks (deploy.guard.Bounds), its float64 statistics made once
        self._bounds = Bounds(runner.norm.stats, max_input_z=None, max_action_z=max_action_z)
        self.serves = A2C2_METHODS[method]

    @property
    def chunk_size(self) -> int:
        return self.runner.chunk_size

    def correct(self, obs: dict, actions, index):
        """The corrected actions; a row outside mean +- max_action_z * std comes back NaN, so
        the tick loop commands the planned action instead and counts the tick."""
        fixed = np.array(self.runner.correct(obs, actions, index), dtype=np.float64)
        if self.max_action_z is None:
            return fixed
        b = self._bounds
        far = (np.abs(fixed - b.action_mean) > self.max_action_z * b.action_std).any(axis=-1)
        fixed[far] = np.nan
        return fixed

    def refusal(self, hello, spec) -> str | None:
        """Why this head cannot correct the server's chunks for this robot (None: it can)."""
        ckpt = self.path.parent.parent
        if hello.fingerprint != self.fingerprint:
            return (f"method={self.method}: the A2C2 head {self.path} was trained on the policy with fingerprint "
                    f"{self.fingerprint}, the server serves fingerprint {hello.fingerprint}; serve the run the head "
                    f"was trained on (`remac-ft serve ckpt={ckpt} method={self.serves}`) or retrain the head on the "
                    f"served policy ({train_hint(self.runner.on, recipe=False)})")
        if hello.method != self.serves:
            return (f"method={self.method} corrects the chunks of method {self.serves}, the server serves "
                    f"{hello.method}; start it with `remac-ft serve ckpt={ckpt} method={self.serves}`")
        h = self.runner.head
        if int(hello.chunk_size) != h.chunk_size:
            return (f"the A2C2 head {self.path} was trained on {h.chunk_size}-step chunks, the server's are "
                    f"{hello.chunk_size}-step; retrain it on the served policy")
        if (int(spec.state_dim), int(spec.action_dim)) != (h.state_dim, h.action_dim):
            return (f"the A2C2 head {self.path} takes {h.state_dim}-dim states and {h.action_dim}-dim actions, the "
                    f"robot has {spec.state_dim} and {spec.action_dim} (obs= or task= differ from its run's)")
        return None


def load_robot_head(ckpt: str | Path, method: str, device: str = "cpu",
                    max_action_z: float | None = DEFAULT_MAX_ACTION_Z) -> RobotHead:
    """The head of ``method`` (an A2C2 method) from ``ckpt``: a run directory (its
    ``a2c2/<policy>``) or a head directory itself; its corrections are bounded like the
    server's chunks (``max_action_z`` training standard deviations from the action mean)."""
    if method not in A2C2_METHODS:
        raise ValueError(f"method={method!r} has no A2C2 head; the A2C2 methods: {', '.join(A2C2_METHODS)}")
    role = strategy_policy(A2C2_METHODS[method])
    p = Path(ckpt)
    d = p if is_head_dir(p) else head_dir(p, role)
    if not is_head_dir(d):
        raise CheckpointError(f"method={method} needs an A2C2 head trained on the {role} policy and {d} holds none; "
                              f"train one with {train_hint(role, p)}")
    head, stats, cfg = load_head(d)
    if cfg.get("on", "base") != role:
        raise CheckpointError(f"{d} is an A2C2 head for the {cfg.get('on')} policy; method={method} corrects the "
                              f"{role} policy's chunks (use method={METHOD_FOR[cfg.get('on')]} with it)")
    fp = cfg.get("policy_fingerprint")
    if not isinstance(fp, str) or not fp:
        raise CheckpointError(f"{d}/config.json has no policy_fingerprint: retrain the head")
    return RobotHead(method, HeadRunner(head, stats, role, device), fp, d, max_action_z)


#: the policy a head was trained on -> the method that uses it
METHOD_FOR = {strategy_policy(inner): m for m, inner in A2C2_METHODS.items()}
