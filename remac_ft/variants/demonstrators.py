"""Multimodal, closed-loop scripted demonstrators for the delay-sensitive variants.

Each strategy (``remac_ft.variants.catalog.STRATEGIES``) is ACT's waypoint plan with a
different hand-over / meeting point or a different speed, so a mixture of them gives a
multimodal action distribution: from the same start, the demonstrations go different ways.

Closed loop where the object moves: while a platform carries the cube
(``remac_ft.variants.conveyor``), the demonstrator re-plans every step from the current
observation (cube position plus its velocity times a short lead), so it intercepts the
moving cube; once the platform lets go (or the gripper starts to close) the plan is
frozen, as ACT's is. Execution noise is corrected in the joint-space replay, whose
commands pull back to the plan (``remac_ft.data.generate``). Interpolation between way points is the same as ACT's
(``remac_ft.data.scripted.ScriptedPolicy``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from remac_ft.data.scripted import ScriptedPolicy, _wp, quat_from_axis_angle, quat_mul

DT = 0.02  # s per control step (gym_aloha.constants.DT; not imported, to keep MuJoCo out)
LEAD_STEPS = 5  # how far ahead (control steps) the pick aims at a moving cube


@dataclass(frozen=True)
class Plan:
    meet: tuple[float, float, float]
    time_scale: float = 1.0  # < 1: every way point sooner (the last stays at the episode end)


TRANSFER_CUBE_PLANS = {
    "ref": Plan((0.0, 0.5, 0.25)),
    "high": Plan((0.0, 0.5, 0.33)),
    "near": Plan((0.0, 0.44, 0.25)),
    "quick": Plan((0.0, 0.5, 0.25), time_scale=0.75),
}
INSERTION_PLANS = {
    "ref": Plan((0.0, 0.5, 0.15)),
    "high": Plan((0.0, 0.5, 0.22)),
    "far": Plan((0.0, 0.56, 0.15)),
}


class _ClosedLoop(ScriptedPolicy):
    close_t = 0  # ACT time of the way point where the gripper starts to close (plan frozen)

    def __init__(self, plan: Plan, noise: float = 0.0, rng: np.random.Generator | None = None):
        super().__init__(noise, rng)
        self.p = plan
        self.frozen = False
        self._init = None

    def _t(self, t: int) -> int:
        return int(round(t * self.p.time_scale))

    def _still(self, obs) -> bool:
        """Nothing left to track: freeze the plan now. Objects that a moving platform
        carries (the end-effector env's privileged ``object_carried`` flag) are tracked
        until the platform lets go; after that an object moves only when the fingers push
        it, and chasing that motion would push it further. Resting objects: the plan of
        the first step stands (as ACT's)."""
        return not bool(obs.get("object_carried", False))

    def __call__(self, obs: dict) -> np.ndarray:
        if self.step_count == 0:
            self._init = (np.asarray(obs["mocap_pose_left"], np.float64), np.asarray(obs["mocap_pose_right"], np.float64))
        elif not self.frozen:
            if self.step_count >= self._t(self.close_t) or self._still(obs):
                self.frozen = True
            else:
                self.left, self.right = self.plan(obs)
        return super().__call__(obs)


class TransferCubeDemonstrator(_ClosedLoop):
    """Right arm picks the (possibly moving) cube, hands it to the left arm at ``plan.meet``."""

    close_t = 130

    def _velocity(self, obs) -> np.ndarray:
        s = np.asarray(obs["env_state"], np.float64)
        return s[7:10] if s.shape[0] >= 10 else np.zeros(3)

    def plan(self, obs):
        init_l, init_r = self._init
        s = np.asarray(obs["env_state"], np.float64)
        box = s[:3] + self._velocity(obs) * LEAD_STEPS * DT
        pick_q = quat_mul(init_r[3:], quat_from_axis_angle([0, 1, 0], -60))
        meet_l_q = quat_from_axis_angle([1, 0, 0], 90)
        meet = np.asarray(self.p.meet)
        t = self._t
        left = [
            _wp(0, init_l[:3], init_l[3:], 0),
            _wp(t(100), meet + [-0.1, 0, -0.02], meet_l_q, 1),
            _wp(t(260), meet + [0.02, 0, -0.02], meet_l_q, 1),
            _wp(t(310), meet + [0.02, 0, -0.02], meet_l_q, 0),
            _wp(t(360), meet + [-0.1, 0, -0.02], [1, 0, 0, 0], 0),
            _wp(400, meet + [-0.1, 0, -0.02], [1, 0, 0, 0], 0),
        ]
        right = [
            _wp(0, init_r[:3], init_r[3:], 0),
            _wp(t(90), box + [0, 0, 0.08], pick_q, 1),
            _wp(t(130), box + [0, 0, -0.015], pick_q, 1),
            _wp(t(170), box + [0, 0, -0.015], pick_q, 0),
            _wp(t(200), meet + [0.05, 0, 0], pick_q, 0),
            _wp(t(220), meet, pick_q, 0),
            _wp(t(310), meet, pick_q, 1),
            _wp(t(360), meet + [0.1, 0, 0], pick_q, 1),
            _wp(400, meet + [0.1, 0, 0], pick_q, 1),
        ]
        return left, right


class InsertionDemonstrator(_ClosedLoop):
    """Left arm lifts the socket, right arm the peg; they meet at ``plan.meet`` to insert."""

    close_t = 170

    def plan(self, obs):
        init_l, init_r = self._init
        state = np.asarray(obs["env_state"], dtype=np.float64)
        peg_xyz, socket_xyz = state[:3], state[7:10]
        right_q = quat_mul(init_r[3:], quat_from_axis_angle([0, 1, 0], -60))
        left_q = quat_mul(init_r[3:], quat_from_axis_angle([0, 1, 0], 60))
        meet = np.asarray(self.p.meet)
        lift_right = 0.00715
        t = self._t
        left = [
            _wp(0, init_l[:3], init_l[3:], 0),
            _wp(t(120), socket_xyz + [0, 0, 0.08], left_q, 1),
            _wp(t(170), socket_xyz + [0, 0, -0.03], left_q, 1),
            _wp(t(220), socket_xyz + [0, 0, -0.03], left_q, 0),
            _wp(t(285), meet + [-0.1, 0, 0], left_q, 0),
            _wp(t(340), meet + [-0.05, 0, 0], left_q, 0),
            _wp(400, meet + [-0.05, 0, 0], left_q, 0),
        ]
        right = [
            _wp(0, init_r[:3], init_r[3:], 0),
            _wp(t(120), peg_xyz + [0, 0, 0.08], right_q, 1),
            _wp(t(170), peg_xyz + [0, 0, -0.03], right_q, 1),
            _wp(t(220), peg_xyz + [0, 0, -0.03], right_q, 0),
            _wp(t(285), meet + [0.1, 0, lift_right], right_q, 0),
            _wp(t(340), meet + [0.05, 0, lift_right], right_q, 0),
            _wp(400, meet + [0.05, 0, lift_right], right_q, 0),
        ]
        return left, right


_FAMILIES = {
    "transfer_cube": (TransferCubeDemonstrator, TRANSFER_CUBE_PLANS),
    "transfer_cube_moving": (TransferCubeDemonstrator, TRANSFER_CUBE_PLANS),
    "insertion": (InsertionDemonstrator, INSERTION_PLANS),
}


def make_demonstrator(task: str, strategy: str, noise: float = 0.0, rng: np.random.Generator | None = None):
    """The scripted demonstrator of ``strategy`` for ``task`` (names: ``catalog.STRATEGIES``)."""
    cls, plans = _FAMILIES[task]
    if strategy not in plans:
        raise ValueError(f"task {task} has no strategy {strategy!r}; its strategies: {', '.join(plans)}")
    return cls(plans[strategy], noise, rng)
