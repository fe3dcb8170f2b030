"""Arrays on the wire: explicit dtype, shape and raw bytes, checked before use.

Nothing that arrives is unpickled or trusted: ``decode`` accepts only the dtypes of the
protocol (float32 arrays, uint8 images), a shape of the expected rank with non-negative
sizes, a byte count that equals the shape's, and finite values for floats; anything else
is a ``WireError`` naming the field and what was wrong (the server turns it into an
INVALID_ARGUMENT reply and keeps serving). Sizes are multiplied as Python integers, so a
declared shape of 2^64 elements cannot wrap around to "0 bytes". ``spec_errors`` does the
same for the handshake's ``RobotSpec`` (every field inside what the proto defines), and
``printable`` makes client-supplied text safe for a log line (escaped, truncated).
"""

from __future__ import annotations

import math
import re

import numpy as np

from remac_ft.deploy import policy_pb2 as pb

DTYPES = {"float32": np.dtype("<f4"), "uint8": np.dtype("u1")}
PROTOCOL = 2
DEFAULT_MAX_MESSAGE_BYTES = 16 * 1024 * 1024  # two 480x640 RGB cameras fit with room to spare
MAX_RANK = 8
LOG_FIELD_CHARS = 200     # client-supplied text in a log line or an error message, at most
MAX_CAMERAS = 16
MAX_IMAGE_SIDE = 8192
_HEX = re.compile(r"[0-9a-f]{1,128}")


class WireError(ValueError):
    """A message field that does not hold what the protocol says it must."""


def encode(array: np.ndarray, dtype: str = "float32") -> pb.Tensor:
    a = np.ascontiguousarray(np.asarray(array), dtype=DTYPES[dtype])
    return pb.Tensor(dtype=dtype, shape=list(a.shape), data=a.tobytes())


def printable(text, limit: int = LOG_FIELD_CHARS, *, backslash: bool = True) -> str:
    """``text`` as one safe line: at most ``limit`` characters of it, every control or
    non-printable character (newline, carriage return, ANSI escape, ...) and (``backslash``)
    the backslash written as its escape, and the number of characters cut off named."""
    s = str(text)
    cut = len(s) - limit
    s = s[:limit] if cut > 0 else s
    out = "".join(c if c.isprintable() and (c != "\\" or not backslash)
                  else c.encode("unicode_escape").decode("ascii") for c in s)
    return out + (f"...(+{cut} chars)" if cut > 0 else "")


def decode(t: pb.Tensor, field: str, *, dtype: str = "float32", shape: tuple | None = None) -> np.ndarray:
    """The array in ``t``; ``shape`` entries that are None match any size."""
    if t.dtype != dtype:
        raise WireError(f"{field}: dtype {printable(repr(t.dtype), 40)}, expected {dtype!r}")
    dims = list(t.shape)
    if len(dims) > MAX_RANK:
        raise WireError(f"{field}: rank {len(dims)} (at most {MAX_RANK})")
    if any(s < 0 for s in dims):
        raise WireError(f"{field}: negative size in shape {dims}")
    if shape is not None:
        if len(dims) != len(shape) or any(w is not None and w != s for w, s in zip(shape, dims)):
            want = "(" + ", ".join("*" if w is None else str(w) for w in shape) + ")"
            raise WireError(f"{field}: shape {tuple(dims)}, expected {want}")
    dt = DTYPES[dtype]
    n = math.prod(dims)  # Python integers: no int64 wrap-around for absurd shapes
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


def spec_errors(robot: pb.RobotSpec) -> list[str]:
    """Every field of a handshake's ``RobotSpec`` outside what ``policy.proto`` defines (empty:
    the spec is well-formed; whether it matches the policy is ``spec_mismatches``)."""
    out = []
    for name in ("action_dim", "state_dim"):
        if getattr(robot, name) < 1:
            out.append(f"{name}: {getattr(robot, name)}, must be >= 1")
    if not robot.state_layout:
        out.append("state_layout: empty (it is required: send the robot's layout string, e.g. "
                   "'transfer_cube:qpos(14)+qvel(14)+env_state(7)'; an empty one is not 'any')")
    elif len(robot.state_layout) > LOG_FIELD_CHARS or not robot.state_layout.isprintable():
        out.append(f"state_layout: {printable(repr(robot.state_layout), 60)} is not a layout string")
    period = robot.control_period_s
    if not (math.isfinite(period) and period > 0):
        out.append(f"control_period_s: {period!r}, must be a finite number of seconds > 0 (e.g. 0.02)")
    if robot.chunk_size < 0:
        out.append(f"chunk_size: {robot.chunk_size}, must be >= 0 (0: any)")
    if robot.horizon < 0:
        out.append(f"horizon: {robot.horizon}, must be >= 0 (0: 1)")
    cams = list(robot.cameras)
    if len(cams) > MAX_CAMERAS:
        out.append(f"cameras: {len(cams)} names (at most {MAX_CAMERAS})")
    elif any(not c or len(c) > 64 or not c.isprintable() for c in cams) or len(set(cams)) != len(cams):
        out.append(f"cameras: {printable(repr(cams), 80)}: names must be distinct, printable, 1-64 characters")
    size = list(robot.image_size)
    if cams and not (len(size) == 2 and all(1 <= v <= MAX_IMAGE_SIDE for v in size)):
        out.append(f"image_size: {size[:4]}, must be [H, W] with 1 <= H, W <= {MAX_IMAGE_SIDE}")
    if not cams and size:
        out.append(f"image_size: {size[:4]} without cameras (a state robot sends none)")
    if robot.fingerprint and not _HEX.fullmatch(robot.fingerprint):
        out.append(f"fingerprint: {printable(repr(robot.fingerprint), 40)} is not a hex fingerprint ('' = any)")
    return out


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
    if not abs(robot.control_period_s - server.control_period_s) <= 1e-9:  # NaN differs too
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
