"""Drive your own (non-ALOHA) robot from a policy trained with ``recipe=flow_dataset``.

A robot talks to ``remac-ft serve`` through ``RobotClient``: it declares its wire spec
(state and action sizes, the state layout, the control period) in the handshake, and the
server refuses it, naming each difference, unless that spec is the one of the dataset the
policy was trained on (``task.name=dataset`` saves that layout with the checkpoint). The
client then runs the asynchronous protocol on wall-clock time: it executes one queued
action per tick, queries every h ticks with the latest observation, the prefix (what it
will execute while the server computes) and its delay estimate, and splices each reply in
at the tick it arrives for.

Replace ``FakeArm`` with your robot: ``get_observation()`` returns ``{"state": (S,) float}``
in the dataset's units and feature order (``data.keys.state``), ``send_action(a)`` commands
the (D,) action. Run it against a served run::

    remac-ft fit recipe=flow_dataset data.dir=DIR data.keys.action=actions
    remac-ft serve ckpt=runs/flow_dataset method=remac port=50051 &
    python examples/own_robot.py --server 127.0.0.1:50051 --ticks 300

or let the example start the server itself: ``python examples/own_robot.py --ckpt runs/flow_dataset``.
"""

from __future__ import annotations

import argparse

import numpy as np

#: what this robot is, as its LeRobot dataset recorded it (info.json): feature -> size, and fps
STATE_FEATURES = {"observation.state": 6}
ACTION_DIM = 6
FPS = 30


class FakeArm:
    """A 6-joint arm whose joints follow the commanded positions with a first-order lag."""

    def __init__(self, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.q = rng.uniform(-0.5, 0.5, ACTION_DIM).astype(np.float32)
        self.commands: list[np.ndarray] = []

    def get_observation(self) -> dict:
        return {"state": self.q.copy()}

    def send_action(self, action) -> None:
        a = np.asarray(action, dtype=np.float32)
        self.commands.append(a)
        self.q = self.q + 0.5 * (a - self.q)


def robot_spec(chunk_size: int = 0, fingerprint: str = ""):
    """The handshake's RobotSpec of this robot: sizes, layout (``dataset:<feature>(<size>)+...``), 1 / fps."""
    from remac_ft.deploy import policy_pb2 as pb

    layout = "dataset:" + "+".join(f"{k}({n})" for k, n in STATE_FEATURES.items())
    return pb.RobotSpec(action_dim=ACTION_DIM, state_dim=sum(STATE_FEATURES.values()), state_layout=layout,
                        control_period_s=1.0 / FPS, chunk_size=int(chunk_size), fingerprint=fingerprint)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--server", help="HOST:PORT of a running `remac-ft serve`")
    ap.add_argument("--ckpt", help="or: a run to serve in this process (port 0)")
    ap.add_argument("--method", default="remac")
    ap.add_argument("--ticks", type=int, default=90)
    ap.add_argument("--h", type=int, default=None, help="query every h ticks (default P/2)")
    args = ap.parse_args(argv)
    if not args.server and not args.ckpt:
        ap.error("give --server HOST:PORT or --ckpt RUN")
    from remac_ft.deploy.client import RobotClient

    server = None
    if args.ckpt:
        from remac_ft.deploy.server import PolicyServer, load_served

        server = PolicyServer(load_served(args.ckpt, args.method), "127.0.0.1", 0)
        args.server = server.address
    client = RobotClient(args.server, robot_spec(), horizon=args.h)
    arm = FakeArm()
    try:
        log = client.run(arm, args.ticks, seed=0)
    finally:
        client.close()
        if server is not None:
            server.stop()
    s = log.summary()
    print(f"{len(arm.commands)} actions sent at {FPS} Hz, {len(log.queries)} chunks, measured delays "
          f"{s['measured_delays']}, starved ticks {s['starved']}, late chunks {s['late']}")
    return {"summary": s, "commands": np.stack(arm.commands)}


if __name__ == "__main__":
    main()
