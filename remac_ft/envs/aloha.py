"""Bimanual ALOHA tasks (transfer cube, insertion) on dm_control/MuJoCo.

The assets, the reward definitions and the object-pose samplers come from the
``gym-aloha`` package; this module only changes what gym-aloha does slowly or globally:

* gym-aloha renders three 480x640 cameras on *every* step, even for state observations.
  Here the observation renders only the cameras asked for, at the size asked for, with
  the fast CPU settings (no shadows, no multisampling) -- SPEC section 6.
* gym-aloha places the objects through a module-level ``BOX_POSE`` global. Here each
  task instance holds its own pose, so many environments can live in one process and the
  seed alone fixes the placement (``sample_box_pose(seed)``).
"""

from __future__ import annotations

import os
import warnings

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import dataclass  # noqa: E402
from typing import Callable, Sequence  # noqa: E402

import numpy as np  # noqa: E402
from dm_control import mujoco  # noqa: E402
from dm_control.rl import control  # noqa: E402
from dm_control.suite import base  # noqa: E402
from gym_aloha.constants import ASSETS_DIR, DT, START_ARM_POSE  # noqa: E402
from gym_aloha.tasks.sim import InsertionTask, TransferCubeTask  # noqa: E402
from gym_aloha.tasks.sim_end_effector import (  # noqa: E402
    InsertionEndEffectorTask,
    TransferCubeEndEffectorTask,
)
from gym_aloha.utils import sample_box_pose, sample_insertion_pose  # noqa: E402

from remac_ft.envs.layouts import STATE_LAYOUTS  # noqa: E402
from remac_ft.variants.conveyor import (  # noqa: E402
    MovingTransferCubeEndEffectorTask,
    MovingTransferCubeTask,
)

ACTION_DIM = 14
QPOS_DIM = 14
SUCCESS_REWARD = 4
# gym-aloha's mocap welds use solimp (0.25, 0.25): under MuJoCo 3.x the arms then lag the
# mocap targets by ~13 cm and the ACT scripted demonstrators almost never succeed (a
# known problem of ACT's scripts on MuJoCo >= 3). A standard stiff impedance restores
# tracking: measured 5/5 transfer-cube and ~50% insertion scripted successes.
EE_WELD_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)
CAMERAS = ("top", "angle", "front_close", "left_wrist", "right_wrist", "left_pillar", "right_pillar")


@dataclass(frozen=True)
class TaskSpec:
    name: str
    xml: str
    ee_xml: str
    joint_task: type
    ee_task: type
    sample_pose: Callable[[int], np.ndarray]
    env_state_dim: int
    episode_len: int = 400


def _insertion_pose(seed: int) -> np.ndarray:
    return np.concatenate(sample_insertion_pose(seed))


TASKS: dict[str, TaskSpec] = {
    "transfer_cube": TaskSpec(
        "transfer_cube",
        "bimanual_viperx_transfer_cube.xml",
        "bimanual_viperx_end_effector_transfer_cube.xml",
        TransferCubeTask,
        TransferCubeEndEffectorTask,
        sample_box_pose,
        7,
    ),
    # the cube rides a platform on a random path until a finger touches it
    # (remac_ft.variants.conveyor); env_state = cube pose (7) + linear velocity (3)
    "transfer_cube_moving": TaskSpec(
        "transfer_cube_moving",
        "bimanual_viperx_transfer_cube.xml",
        "bimanual_viperx_end_effector_transfer_cube.xml",
        MovingTransferCubeTask,
        MovingTransferCubeEndEffectorTask,
        sample_box_pose,
        10,
    ),
    "insertion": TaskSpec(
        "insertion",
        "bimanual_viperx_insertion.xml",
        "bimanual_viperx_end_effector_insertion.xml",
        InsertionTask,
        InsertionEndEffectorTask,
        _insertion_pose,
        14,
    ),
}


def task_spec(name: str) -> TaskSpec:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}")
    return TASKS[name]


def apply_fast_render_settings(physics: mujoco.Physics) -> None:
    """No shadows and no multisampling: ~10 ms instead of ~80 ms a 120x160 frame on a CPU.

    Must run before the first render, because the offscreen context reads ``offsamples``
    when it is created.
    """
    physics.model.vis.quality.offsamples = 0
    physics.model.light_castshadow[:] = 0


class _ObservationMixin:
    """Observation without gym-aloha's unconditional 3 x 480x640 renders, and a per-instance
    object pose instead of the module-level ``BOX_POSE``."""

    cameras: Sequence[str] = ()
    image_size: tuple[int, int] = (120, 160)
    object_pose: np.ndarray | None = None

    def _render_images(self, physics) -> dict[str, np.ndarray]:
        h, w = self.image_size
        return {cam: physics.render(height=h, width=w, camera_id=cam) for cam in self.cameras}

    def _env_state(self, physics) -> np.ndarray:
        state = physics.data.qpos.copy()[16:]
        extra = getattr(self, "extra_env_state", None)  # task variants (remac_ft.variants)
        return state if extra is None else np.concatenate([state, extra(physics)])

    def _observation(self, physics) -> dict:
        return {
            "qpos": self.get_qpos(physics),
            "qvel": self.get_qvel(physics),
            "env_state": self._env_state(physics),
            "images": self._render_images(physics),
        }

    def _init_dynamics(self, physics) -> None:
        hook = getattr(self, "init_dynamics", None)  # task variants with moving objects
        if hook is not None:
            hook(physics)


class JointTask(_ObservationMixin):
    """Mixin over gym-aloha's joint-position tasks (reward and action mapping unchanged)."""

    def initialize_episode(self, physics):
        if self.object_pose is None:
            raise RuntimeError("object_pose must be set before reset (AlohaEnv.reset does it)")
        with physics.reset_context():
            physics.named.data.qpos[:16] = START_ARM_POSE
            np.copyto(physics.data.ctrl, START_ARM_POSE)
            physics.named.data.qpos[16:] = self.object_pose
        self._init_dynamics(physics)
        base.Task.initialize_episode(self, physics)

    def get_observation(self, physics):
        return self._observation(physics)


class EndEffectorTask(_ObservationMixin):
    """Mixin over gym-aloha's mocap (end-effector) tasks, used by the scripted demonstrators."""

    def initialize_episode(self, physics):
        if self.object_pose is None:
            raise RuntimeError("object_pose must be set before reset")
        self.initialize_robots(physics)
        np.copyto(physics.data.qpos[16:], self.object_pose)
        self._init_dynamics(physics)
        base.Task.initialize_episode(self, physics)

    def get_observation(self, physics):
        return {
            **self._observation(physics),
            "mocap_pose_left": np.concatenate([physics.data.mocap_pos[0], physics.data.mocap_quat[0]]).copy(),
            "mocap_pose_right": np.concatenate([physics.data.mocap_pos[1], physics.data.mocap_quat[1]]).copy(),
            "gripper_ctrl": physics.data.ctrl.copy(),
            # privileged, for the demonstrators: a moving platform still carries the object
            "object_carried": np.asarray(float(getattr(self, "carried", False))),
        }


_TASK_CLASSES: dict[tuple[str, bool], type] = {}


def _task_class(spec: TaskSpec, end_effector: bool) -> type:
    key = (spec.name, end_effector)
    if key not in _TASK_CLASSES:
        mixin, parent = (EndEffectorTask, spec.ee_task) if end_effector else (JointTask, spec.joint_task)
        _TASK_CLASSES[key] = type(f"{parent.__name__}Fast", (mixin, parent), {})
    return _TASK_CLASSES[key]


class AlohaEnv:
    """One bimanual ALOHA episode at a time, with a Gymnasium-style API.

    ``obs_mode="state"`` observes joint positions, velocities and the object pose(s);
    ``obs_mode="pixels"`` observes joint positions and the named cameras (uint8 HxWx3).
    ``end_effector=True`` builds the mocap-controlled variant used by the scripted
    demonstrators (actions are [xyz, quat, gripper] per arm).
    """

    def __init__(
        self,
        task: str = "transfer_cube",
        obs_mode: str = "state",
        cameras: Sequence[str] = ("top",),
        image_size: Sequence[int] = (120, 160),
        episode_len: int | None = None,
        end_effector: bool = False,
    ):
        if obs_mode not in STATE_LAYOUTS:
            raise ValueError(f"obs_mode must be one of {', '.join(STATE_LAYOUTS)}, got {obs_mode!r}")
        self.spec = task_spec(task)
        self.task_name = task
        self.obs_mode = obs_mode
        self.end_effector = end_effector
        self.episode_len = int(episode_len or self.spec.episode_len)
        cams = tuple(cameras) if obs_mode == "pixels" else ()
        for cam in cams:
            if cam not in CAMERAS:
                raise ValueError(f"unknown camera {cam!r}; valid cameras: {', '.join(CAMERAS)}")
        xml = self.spec.ee_xml if end_effector else self.spec.xml
        physics = mujoco.Physics.from_xml_path(str(ASSETS_DIR / xml))
        apply_fast_render_settings(physics)
        if end_effector:
            physics.model.eq_solimp[:] = EE_WELD_SOLIMP
        self._task = _task_class(self.spec, end_effector)()
        self._task.cameras = cams
        self._task.image_size = (int(image_size[0]), int(image_size[1]))
        self._env = control.Environment(
            physics, self._task, time_limit=float("inf"), control_timestep=DT, flat_observation=False
        )
        self.dt = DT
        self.t = 0
        self.seed: int | None = None
        self.physics_error: str | None = None  # set when a step left MuJoCo's state invalid
        self._last_obs: dict | None = None

    @property
    def physics(self) -> mujoco.Physics:
        return self._env.physics

    @property
    def cameras(self) -> tuple[str, ...]:
        return self._task.cameras

    def reset(self, seed: int):
        """Start an episode; the seed alone fixes the object placement."""
        self.seed = int(seed)
        self._task.object_pose = np.asarray(self.spec.sample_pose(self.seed), dtype=np.float64)
        self._task.random.seed(self.seed)
        self._task.episode_seed = self.seed  # read by task variants whose motion the seed fixes
        self.t = 0
        self.physics_error = None
        ts = self._env.reset()
        self._last_obs = self._format(ts.observation)
        return self._last_obs, {"is_success": False, "seed": self.seed}

    def step(self, action):
        """One control step. An action that drives MuJoCo into an invalid state (NaN
        commands, exploding accelerations) ends the episode as a failure: from then on the
        env returns its last observation and reward 0 (one warning says so), instead of
        raising and taking a whole evaluation down with it."""
        action = np.asarray(action, dtype=np.float64)
        reward = 0.0
        if self.physics_error is None:
            try:
                ts = self._env.step(action)
            except control.PhysicsError as e:
                self.physics_error = f"step {self.t}: {e}"
                warnings.warn(f"{self.spec.name} seed {self.seed}: the simulation became invalid at "
                              f"{self.physics_error}; the episode counts as failed from here", stacklevel=2)
            else:
                self._last_obs = self._format(ts.observation)
                reward = float(ts.reward or 0.0)
        self.t += 1
        success = reward >= SUCCESS_REWARD
        truncated = self.t >= self.episode_len and not success
        info = {"is_success": success, "physics_error": self.physics_error}
        return self._last_obs, reward, success, truncated, info

    def displace_object(self, offset_xy: Sequence[float]) -> None:
        """Move the (first) object on the table by ``offset_xy`` metres, keeping it at rest.

        Used by the evaluation's perturbation stress test: a stale prefix hurts most when
        the world changes under it.
        """
        # (not reset_context(): that resets the whole simulation first)
        self.physics.data.qpos[16:18] += np.asarray(offset_xy, dtype=np.float64)
        self.physics.data.qvel[16:] = 0.0
        self.physics.forward()

    def _format(self, raw) -> dict:
        obs = {
            "qpos": np.asarray(raw["qpos"], dtype=np.float32),
            "qvel": np.asarray(raw["qvel"], dtype=np.float32),
            "env_state": np.asarray(raw["env_state"], dtype=np.float32),
        }
        if self.obs_mode == "pixels":
            obs["images"] = {k: np.ascontiguousarray(v) for k, v in raw["images"].items()}
        if self.end_effector:
            for k in ("mocap_pose_left", "mocap_pose_right", "gripper_ctrl", "object_carried"):
                obs[k] = np.asarray(raw[k])
        return obs

    def close(self) -> None:
        pass


def state_vector(obs: dict, obs_mode: str) -> np.ndarray:
    """The flat low-dimensional input a policy sees, laid out by ``STATE_LAYOUTS``."""
    return np.concatenate([np.asarray(obs[k]).ravel() for k in STATE_LAYOUTS[obs_mode]]).astype(np.float32)


def state_dim(task: str, obs_mode: str) -> int:
    sizes = {"qpos": QPOS_DIM, "qvel": QPOS_DIM, "env_state": task_spec(task).env_state_dim}
    return sum(sizes[k] for k in STATE_LAYOUTS[obs_mode])
