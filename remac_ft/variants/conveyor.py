"""Transfer cube on a moving platform: the cube is carried along a random path until a
gripper finger comes within reach (then the platform lets go and the cube is an ordinary free
body again). A stale observation of the cube is wrong by how far the platform moved.

The path is fixed by the episode seed alone (``episode_seed`` is set by ``AlohaEnv.reset``
before every episode), so the end-effector rollout of a demonstration, its joint-space
replay and every evaluation of that seed see the same motion. The platform is kinematic:
before every control step the cube's planar position is set to the path and its velocity
to the path's velocity; MuJoCo integrates the contacts as usual. The policy observes the
cube's pose and its linear velocity (``extra_env_state``), so a fresh observation tells it
where the cube is heading; what it cannot know is the next random turn of the path.

Motion: piecewise-constant velocity. Each segment lasts ``SEGMENT_STEPS`` control steps
(uniform), heads for a random point of the placement area (gym-aloha's
``sample_box_pose`` range, x in [0, 0.2] m, y in [0.4, 0.6] m) at a random speed in
``SPEED`` m/s.
"""

from __future__ import annotations

import numpy as np
from gym_aloha.constants import DT
from gym_aloha.tasks.sim import TransferCubeTask
from gym_aloha.tasks.sim_end_effector import TransferCubeEndEffectorTask

SPEED = (0.04, 0.10)  # m/s
SEGMENT_STEPS = (12, 40)  # control steps per straight segment
AREA = ((0.0, 0.2), (0.4, 0.6))  # x, y range of the path's way points (m)
_PATH_STREAM = 0xC0FE  # rng stream of the path, next to the episode seed
_FINGERS = ("vx300s_left/10_left_gripper_finger", "vx300s_left/10_right_gripper_finger",
            "vx300s_right/10_left_gripper_finger", "vx300s_right/10_right_gripper_finger")
_LIFT = 0.01  # m above its starting height: the cube has left the platform
_REACH = 0.06  # m: the platform stops when a finger comes this close to the cube's centre


def platform_path(seed: int, start_xy, steps: int) -> np.ndarray:
    """(steps + 1, 2) planar positions of the platform, step 0 at ``start_xy``."""
    rng = np.random.default_rng([int(seed), _PATH_STREAM])
    lo = np.array([AREA[0][0], AREA[1][0]])
    hi = np.array([AREA[0][1], AREA[1][1]])
    pos = np.asarray(start_xy, dtype=np.float64).copy()
    out = [pos.copy()]
    while len(out) <= steps:
        goal = rng.uniform(lo, hi)
        speed = rng.uniform(*SPEED)
        n = int(rng.integers(SEGMENT_STEPS[0], SEGMENT_STEPS[1] + 1))
        delta = goal - pos
        dist = float(np.linalg.norm(delta))
        vel = delta / dist * speed if dist > 1e-9 else np.zeros(2)
        for _ in range(n):
            step = vel * DT
            if np.linalg.norm(goal - pos) <= np.linalg.norm(step):  # arrived: wait there
                pos = goal.copy()
                vel = np.zeros(2)
            else:
                pos = pos + step
            out.append(pos.copy())
    return np.stack(out[: steps + 1])


class _Platform:
    """Mixed into gym-aloha's transfer-cube tasks (joint and end-effector)."""

    episode_seed: int = 0
    path_steps: int = 1000  # longer than any episode; the path is cheap

    def init_dynamics(self, physics) -> None:
        start = physics.data.qpos[16:18].copy()
        self._path = platform_path(self.episode_seed, start, self.path_steps)
        self._z0 = float(physics.data.qpos[18])
        self._step = 0
        self.carried = True
        self._finger_ids = {physics.model.name2id(n, "geom") for n in _FINGERS}
        self._box_id = physics.model.name2id("red_box", "geom")

    def _touched(self, physics) -> bool:
        """A finger touches the cube or is about to (moving the cube into a finger would
        make MuJoCo's contact solver blow up)."""
        box = physics.data.geom_xpos[self._box_id]
        for g in self._finger_ids:
            if np.linalg.norm(physics.data.geom_xpos[g] - box) < _REACH:
                return True
        for i in range(physics.data.ncon):
            c = physics.data.contact[i]
            pair = {int(c.geom1), int(c.geom2)}
            if self._box_id in pair and pair & self._finger_ids:
                return True
        return False

    def platform_velocity(self) -> np.ndarray:
        """The velocity the platform will move the cube with in the next control step."""
        k = min(self._step, len(self._path) - 2)
        return (self._path[k + 1] - self._path[k]) / DT

    def before_step(self, action, physics):
        super().before_step(action, physics)
        if self.carried and (self._touched(physics) or physics.data.qpos[18] > self._z0 + _LIFT):
            self.carried = False
        if self.carried:
            k = min(self._step, len(self._path) - 2)
            physics.data.qpos[16:18] = self._path[k]
            physics.data.qvel[16:18] = (self._path[k + 1] - self._path[k]) / DT
            physics.data.qvel[18:22] = 0.0
        self._step += 1

    def extra_env_state(self, physics) -> np.ndarray:
        """The cube's linear velocity (m/s), appended to its pose in ``env_state``: the
        platform's while it carries the cube (table friction stops the free body within a
        physics substep, so MuJoCo's own velocity would read ~0), then MuJoCo's."""
        if getattr(self, "carried", False):
            return np.concatenate([self.platform_velocity(), [0.0]])
        return physics.data.qvel[16:19].copy()


class MovingTransferCubeTask(_Platform, TransferCubeTask):
    pass


class MovingTransferCubeEndEffectorTask(_Platform, TransferCubeEndEffectorTask):
    pass
