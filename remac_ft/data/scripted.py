"""Scripted end-effector demonstrators for the ALOHA tasks (after the ACT repository).

Each demonstrator plans mocap waypoints from the first observation (object pose, initial
mocap poses), then plays them open loop, linearly interpolating position, quaternion and
gripper between waypoints. The waypoint tables follow ACT's ``scripted_policy.py``.
"""

from __future__ import annotations

import numpy as np


def quat_from_axis_angle(axis, degrees: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    half = np.deg2rad(degrees) / 2.0
    return np.concatenate([[np.cos(half)], np.sin(half) * axis])


def quat_mul(q1, q2) -> np.ndarray:
    """Hamilton product q1 * q2, quaternions as (w, x, y, z)."""
    w1, x1, y1, z1 = q1
    w2, x2, y2, z2 = q2
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _wp(t, xyz, quat, gripper):
    return {"t": t, "xyz": np.asarray(xyz, dtype=np.float64), "quat": np.asarray(quat, dtype=np.float64), "gripper": float(gripper)}


class ScriptedPolicy:
    """Open-loop waypoint follower; ``noise`` adds uniform xyz jitter (ACT's inject_noise)."""

    def __init__(self, noise: float = 0.0, rng: np.random.Generator | None = None):
        self.noise = float(noise)
        self.rng = rng or np.random.default_rng(0)
        self.step_count = 0
        self.left: list[dict] = []
        self.right: list[dict] = []

    def plan(self, obs: dict) -> tuple[list[dict], list[dict]]:
        raise NotImplementedError

    @staticmethod
    def _interpolate(traj: list[dict], t: int):
        # the last waypoint at or before t, and the one after it
        i = max(k for k, w in enumerate(traj) if w["t"] <= t)
        cur = traj[i]
        nxt = traj[min(i + 1, len(traj) - 1)]
        frac = (t - cur["t"]) / (nxt["t"] - cur["t"] + 1e-8)
        return tuple(cur[k] + (nxt[k] - cur[k]) * frac for k in ("xyz", "quat", "gripper"))

    def __call__(self, obs: dict) -> np.ndarray:
        if self.step_count == 0:
            self.left, self.right = self.plan(obs)
        arms = []
        for traj in (self.left, self.right):
            xyz, quat, grip = self._interpolate(traj, self.step_count)
            if self.noise > 0:
                xyz = xyz + self.rng.uniform(-self.noise, self.noise, 3)
            arms.append(np.concatenate([xyz, quat, [grip]]))
        self.step_count += 1
        return np.concatenate(arms)


class TransferCubePolicy(ScriptedPolicy):
    """Right arm picks the cube, meets the left arm mid-air and hands it over."""

    def plan(self, obs):
        init_l, init_r = obs["mocap_pose_left"], obs["mocap_pose_right"]
        box_xyz = np.asarray(obs["env_state"][:3], dtype=np.float64)
        pick_q = quat_mul(init_r[3:], quat_from_axis_angle([0, 1, 0], -60))
        meet_l_q = quat_from_axis_angle([1, 0, 0], 90)
        meet = np.array([0.0, 0.5, 0.25])
        left = [
            _wp(0, init_l[:3], init_l[3:], 0),
            _wp(100, meet + [-0.1, 0, -0.02], meet_l_q, 1),
            _wp(260, meet + [0.02, 0, -0.02], meet_l_q, 1),
            _wp(310, meet + [0.02, 0, -0.02], meet_l_q, 0),
            _wp(360, meet + [-0.1, 0, -0.02], [1, 0, 0, 0], 0),
            _wp(400, meet + [-0.1, 0, -0.02], [1, 0, 0, 0], 0),
        ]
        right = [
            _wp(0, init_r[:3], init_r[3:], 0),
            _wp(90, box_xyz + [0, 0, 0.08], pick_q, 1),
            _wp(130, box_xyz + [0, 0, -0.015], pick_q, 1),
            _wp(170, box_xyz + [0, 0, -0.015], pick_q, 0),
            _wp(200, meet + [0.05, 0, 0], pick_q, 0),
            _wp(220, meet, pick_q, 0),
            _wp(310, meet, pick_q, 1),
            _wp(360, meet + [0.1, 0, 0], pick_q, 1),
            _wp(400, meet + [0.1, 0, 0], pick_q, 1),
        ]
        return left, right


class InsertionPolicy(ScriptedPolicy):
    """Left arm lifts the socket, right arm lifts the peg, and they meet to insert."""

    def plan(self, obs):
        init_l, init_r = obs["mocap_pose_left"], obs["mocap_pose_right"]
        state = np.asarray(obs["env_state"], dtype=np.float64)
        peg_xyz, socket_xyz = state[:3], state[7:10]
        right_q = quat_mul(init_r[3:], quat_from_axis_angle([0, 1, 0], -60))
        left_q = quat_mul(init_r[3:], quat_from_axis_angle([0, 1, 0], 60))
        meet = np.array([0.0, 0.5, 0.15])
        lift_right = 0.00715
        left = [
            _wp(0, init_l[:3], init_l[3:], 0),
            _wp(120, socket_xyz + [0, 0, 0.08], left_q, 1),
            _wp(170, socket_xyz + [0, 0, -0.03], left_q, 1),
            _wp(220, socket_xyz + [0, 0, -0.03], left_q, 0),
            _wp(285, meet + [-0.1, 0, 0], left_q, 0),
            _wp(340, meet + [-0.05, 0, 0], left_q, 0),
            _wp(400, meet + [-0.05, 0, 0], left_q, 0),
        ]
        right = [
            _wp(0, init_r[:3], init_r[3:], 0),
            _wp(120, peg_xyz + [0, 0, 0.08], right_q, 1),
            _wp(170, peg_xyz + [0, 0, -0.03], right_q, 1),
            _wp(220, peg_xyz + [0, 0, -0.03], right_q, 0),
            _wp(285, meet + [0.1, 0, lift_right], right_q, 0),
            _wp(340, meet + [0.05, 0, lift_right], right_q, 0),
            _wp(400, meet + [0.05, 0, lift_right], right_q, 0),
        ]
        return left, right


SCRIPTED_POLICIES = {"transfer_cube": TransferCubePolicy, "insertion": InsertionPolicy}
