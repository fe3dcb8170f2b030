"""Arrays on the wire: explicit dtype, shape and raw bytes, checked before use.

Nothing that arrives is unpickled or trusted: ``decode`` accepts only the dtypes of the
protocol (float32 arrays, uint8 images), a shape of the expected rank with non-negative
sizes, a byte count that equals the shape's, and finite values for floats; anything else
is a ``WireError`` naming the field and what was wrong (the server turns it into an
INVALID_ARGUMENT reply and keeps serving).
"""

from __future__ import annotations

import numpy as np

from remac_ft.deploy import policy_pb2 as pb

DTYPES = {"float32": np.dtype("<f4"), "uint8": np.dtype("u1")}
PROTOCOL = 1
DEFAULT_MAX_MESSAGE_BYTES = 16 * 1024 * 1024  # two 480x640 RGB cameras fit with room to spare


class WireError(ValueError):
    """A message field that does not hold what the protocol says it must."""


def encode(array: np.ndarray, dtype: str = "float32") -> pb.Tensor:
    a = np.ascontiguousarray(np.asarray(array), dtype=DTYPES[dtype])
    return pb.Tensor(dtype=dtype, shape=list(a.shape), data=a.tobytes())


def decode(t: pb.Tensor, field: str, *, dtype: str = "float32", shape: tuple | None = None) -> np.ndarray:
    """The array in ``t``; ``shape`` entries that are None match any size."""
    if t.dtype != dtype:
        raise WireError(f"{field}: dtype {t.dtype!r}, expected {dtype!r}")
    dims = list(t.shape)
    if any(s < 0 for s in dims):
        raise WireError(f"{field}: negative size in shape {dims}")
    if shape is not None:
        if len(dims) != len(shape) or any(w is not None and w != s for w, s in zip(shape, dims)):
            want = "(" + ", ".join("*" if w is None else str(w) for w in shape) + ")"
            raise WireError(f"{field}: shape {tuple(dims)}, expected {want}")
    dt = DTYPES[dtype]
    n = int(np.prod(dims, dtype=np.int64)) if dims else 1
    if len(t.data) != n * dt.itemsize:
        raise WireError(f"{field}: {len(t.data)} bytes for shape {tuple(dims)} {dtype} "
                        f"(needs {n * dt.itemsize})")
    a = np.frombuffer(t.data, dtype=dt).reshape(dims).copy()  # writable, owns its memory
    if dt.kind == "f" and not np.isfinite(a).all():
        raise WireError(f"{field}: holds NaN or infinite values")
    return a


def state_layout(task: str, obs_mode: str) -> str:
    """The state vector's layout as a string both sides can compare, e.g.
    ``transfer_cube:qpos(14)+qvel(14)+env_state(7)``."""
    from remac_ft.envs.aloha import QPOS_DIM, task_spec
    from remac_ft.envs.layouts import STATE_LAYOUTS

    sizes = {"qpos": QPOS_DIM, "qvel": QPOS_DIM, "env_state": task_spec(task).env_state_dim}
    return f"{task}:" + "+".join(f"{k}({sizes[k]})" for k in STATE_LAYOUTS[obs_mode])


def dataset_state_layout(layout: dict) -> str:
    """A task.name=dataset policy's state layout: its features in order with their sizes, e.g.
    ``dataset:observation.state(6)+observation.velocity(6)``."""
    return "dataset:" + "+".join(f"{k}({n})" for k, n in zip(layout["state_keys"], layout["state_sizes"]))


def served_layout(run) -> tuple[str, float]:
    """(state layout, control period in s) the handshake announces for a loaded run: the
    simulator's for an ALOHA task, the dataset's (1 / fps) for task.name=dataset."""
    layout = getattr(run, "layout", None)
    if layout is not None:
        if not layout.get("fps"):
            raise ValueError("the run's dataset records no fps (an HDF5 dataset without a dt attribute), so "
                             "the control period is unknown; record dt in the episode files")
        return dataset_state_layout(layout), 1.0 / float(layout["fps"])
    from remac_ft.envs.aloha import DT

    return state_layout(run.task["name"], run.task["obs"]), float(DT)


def spec_mismatches(server: pb.HelloReply, robot: pb.RobotSpec, server_cameras=(), server_image_size=()) -> list[str]:
    """Every way the robot's spec differs from the served policy's (empty: they match)."""
    out = []
    if robot.action_dim != server.action_dim:
        out.append(f"action_dim: the robot sends {robot.action_dim}-dim actions, the policy "
                   f"produces {server.action_dim}")
    if robot.state_dim != server.state_dim:
        out.append(f"state_dim: the robot's state has {robot.state_dim} entries, the policy "
                   f"takes {server.state_dim}")
    if robot.state_layout and server.state_layout and robot.state_layout != server.state_layout:
        out.append(f"state_layout: robot {robot.state_layout!r}, policy {server.state_layout!r}")
    if abs(robot.control_period_s - server.control_period_s) > 1e-9:
        out.append(f"control_period_s: robot {robot.control_period_s:g} s, policy trained at "
                   f"{server.control_period_s:g} s")
    if robot.chunk_size and robot.chunk_size != server.chunk_size:
        out.append(f"chunk_size: robot expects {robot.chunk_size}, policy has {server.chunk_size}")
    if robot.fingerprint and robot.fingerprint != server.fingerprint:
        out.append(f"fingerprint: robot pinned {robot.fingerprint}, server has {server.fingerprint}")
    if list(robot.cameras) != list(server_cameras):
        out.append(f"cameras: robot sends {list(robot.cameras)}, policy takes {list(server_cameras)}")
    elif server_cameras and list(robot.image_size) != list(server_image_size):
        out.append(f"image_size: robot {list(robot.image_size)}, policy {list(server_image_size)}")
    return out
