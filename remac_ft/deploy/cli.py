"""``remac-ft serve`` and ``remac-ft robot``: the command-line glue of the deployment path.

These two commands take their own small set of ``key=value`` keys (a server or a robot is
not a recipe: nothing here trains or reads a dataset). A key that does not exist or a
value of the wrong type is a ``ConfigError`` (exit 2) naming the key and the valid ones;
a server that refuses the robot or cannot be reached is a ``DeployError`` (exit 1).
"""

from __future__ import annotations

import difflib
import os
import signal
import threading
import time
from pathlib import Path

from remac_ft.config.loader import ConfigError

SERVE_KEYS = {
    "ckpt": (str, None), "method": (str, "remac"), "host": (str, "127.0.0.1"), "port": (int, 50051),
    "token": (str, None), "device": (str, "cpu"), "num_steps": (int, None), "max_sessions": (int, 4),
    "max_message_bytes": (int, 16 * 1024 * 1024), "threads": (int, 1),
}
ROBOT_KEYS = {
    "server": (str, "127.0.0.1:50051"), "task": (str, "transfer_cube"), "obs": (str, "state"),
    "episodes": (int, 1), "seed": (int, 0), "h": (int, None), "injected_latency": (float, 0.0),
    "window": (int, 5), "token": (str, None), "out": (str, None), "episode_len": (int, 400),
    "retry_after": (float, 0.5), "deadline": (float, 5.0), "connect_timeout": (float, 30.0),
    "fingerprint": (str, ""), "cameras": (str, "top"), "image_size": (str, "120x160"),
}

SERVE_HELP = """\
usage: remac-ft serve ckpt=RUN [method=remac] [host=127.0.0.1] [port=50051] [token=SECRET]

Serve a policy over gRPC for `remac-ft robot` (or your own RobotClient): chunk requests
carry the observation, the prefix and the delay estimate, and are answered with the same
execution strategies as `remac-ft eval`, one model call at a time, each reply with the
server's compute time. Binds loopback unless host= says otherwise (no TLS: use a trusted
network). Ctrl-C stops it cleanly.

keys:
  ckpt=RUN              run directory (base/, remac/), REMAC output dir, or a (merged) checkpoint
  method=NAME           naive | rtc | remac | remac+rtc | remac+naive | bid | remac+bid | ttrtc
  host=127.0.0.1        address to bind (0.0.0.0: every interface, an explicit choice)
  port=50051            TCP port (0: pick a free one, printed at start)
  token=SECRET          shared token every call must carry (or $REMAC_FT_TOKEN)
  num_steps=N           sampling steps (default: the run's sampling.num_steps)
  max_sessions=4        robots served at once; more are refused with a clear message
  max_message_bytes=N   largest request accepted (default 16 MiB)
  device=cpu            torch device;  threads=1  torch intra-op threads

examples:
  remac-ft serve ckpt=runs/flow_transfer_cube method=remac
  remac-ft serve ckpt=runs/flow_transfer_cube method=rtc port=50052 token=s3cret
"""

ROBOT_HELP = """\
usage: remac-ft robot server=HOST:PORT task=transfer_cube episodes=N [injected_latency=0.075] [key=value ...]

Drive the ALOHA simulator on wall-clock time (one action per 0.02 s tick) from a policy
served by `remac-ft serve`: the client queues the chunk's actions, queries every h ticks
with the observation, the prefix and the delay estimate (max of the last `window`
measured delays), splices each reply in at the tick it arrives for, holds the last
action when the server is gone and reconnects when it is back. Prints per episode the
success, the measured delays, starved ticks (last action held), late chunks (discarded)
and outages; writes everything to out= (JSON).

keys:
  server=127.0.0.1:50051  the policy server
  task=transfer_cube      transfer_cube | insertion;  obs=state|state_noqvel|qpos|pixels
  episodes=1              episodes, on the evaluation seeds of seed= (never a training placement)
  seed=0                  evaluation seed block (remac_ft/seeds.py)
  h=N                     query every h ticks (default P/2)
  injected_latency=0.0    seconds added to every reply (0.075, 0.150: the paper's injections)
  window=5                delay estimate = max of the last `window` measured delays
  token=SECRET            the server's token (or $REMAC_FT_TOKEN)
  fingerprint=HEX         refuse a server whose policy fingerprint differs
  episode_len=400         ticks per episode
  retry_after=0.5         re-send a query unanswered for this long (s); deadline=5.0 per call
  connect_timeout=30      seconds to wait for the server at the start of an episode
  out=FILE.json           results file (default runs/robot/robot_<time>.json)
  cameras=top image_size=120x160   pixel policies only

examples:
  remac-ft robot server=127.0.0.1:50051 task=transfer_cube episodes=20
  remac-ft robot server=127.0.0.1:50051 task=transfer_cube episodes=20 injected_latency=0.075 h=8 out=robot.json
"""


class DeployError(ValueError):
    """The server refused the robot, or could not be reached (exit code 1)."""


def parse(args: list[str], keys: dict, command: str) -> dict:
    out = {k: default for k, (_, default) in keys.items()}
    for a in args:
        if "=" not in a:
            raise ConfigError(f"`remac-ft {command}` takes key=value arguments, got {a!r} "
                              f"(see `remac-ft {command} --help`)")
        k, v = a.split("=", 1)
        if k not in keys:
            near = difflib.get_close_matches(k, list(keys), n=3)
            hint = f"; did you mean {', '.join(near)}?" if near else ""
            raise ConfigError(f"unknown key {k!r} for `remac-ft {command}`{hint} (keys: {', '.join(keys)})")
        kind = keys[k][0]
        if v.lower() in ("null", "none", "") and keys[k][1] is None:
            out[k] = None
            continue
        try:
            out[k] = kind(v)
        except ValueError:
            raise ConfigError(f"{k}={v!r} is not a valid {kind.__name__}") from None
    return out


def _need_grpc() -> None:
    try:
        import grpc  # noqa: F401
        import google.protobuf  # noqa: F401
    except ModuleNotFoundError as ex:
        raise DeployError(f"{ex.name} is not installed: pip install 'remac-ft[serve]'") from None


def _token(value: str | None) -> str | None:
    return value or os.environ.get("REMAC_FT_TOKEN") or None


def cmd_serve(args: list[str]) -> int:
    cfg = parse(args, SERVE_KEYS, "serve")
    if not cfg["ckpt"]:
        raise ConfigError("`remac-ft serve` needs ckpt=RUN (see `remac-ft serve --help`)")
    if not 0 <= cfg["port"] <= 65535:
        raise ConfigError(f"port={cfg['port']} is not a TCP port (0..65535)")
    _need_grpc()
    import torch

    from remac_ft.deploy.server import LOOPBACK, PolicyServer, load_served
    from remac_ft.execution.strategies import STRATEGIES, MissingPolicy, NotApplicable

    if cfg["method"] not in STRATEGIES:
        raise ConfigError(f"method={cfg['method']!r} is unknown; valid: {', '.join(STRATEGIES)}")
    torch.set_num_threads(max(1, cfg["threads"]))
    try:
        served = load_served(cfg["ckpt"], cfg["method"], device=cfg["device"], num_steps=cfg["num_steps"])
    except (MissingPolicy, NotApplicable) as ex:
        raise DeployError(str(ex)) from None
    try:
        server = PolicyServer(served, cfg["host"], cfg["port"], token=_token(cfg["token"]),
                              max_sessions=cfg["max_sessions"], max_message_bytes=cfg["max_message_bytes"])
    except (OSError, RuntimeError) as ex:
        raise DeployError(f"cannot listen on {cfg['host']}:{cfg['port']}: {ex}") from None
    pol = served.strategy.runner.policy
    print(f"[remac-ft serve] {served.strategy.name} on {pol.policy_type} (P={served.strategy.chunk_size}, "
          f"fingerprint {served.fingerprint}) listening on {server.address}"
          f"{'' if cfg['host'] in LOOPBACK else ' (not loopback: traffic is unencrypted)'}"
          f"{', token required' if _token(cfg['token']) else ''}", flush=True)
    done = threading.Event()

    def _term(signum, frame):  # SIGTERM and Ctrl-C: one clean stop
        done.set()

    # SIGINT too: a server started in the background by a non-interactive shell inherits SIGINT
    # ignored, and Python then never raises KeyboardInterrupt, so Ctrl-C (kill -INT) did nothing
    signal.signal(signal.SIGTERM, _term)
    signal.signal(signal.SIGINT, _term)
    while not done.wait(0.2):
        pass
    server.stop(grace=1.0)
    print(f"[remac-ft serve] stopped ({server.servicer.requests} requests, {server.servicer.errors} errors)",
          flush=True)
    return 0


def run_robot(cfg: dict, argv: list[str] | None = None, log=print) -> dict:
    """Run ``cfg["episodes"]`` simulated episodes through a server; returns the results dict
    (also written to ``cfg["out"]``)."""
    from remac_ft.deploy.client import Refused, RobotClient, ServerUnavailable, robot_spec
    from remac_ft.envs.aloha import AlohaEnv
    from remac_ft.execution.metrics import wilson_interval
    from remac_ft.execution.realtime import SimRobot
    from remac_ft.execution.report import write_json
    from remac_ft.seeds import eval_seeds

    try:
        size = [int(v) for v in cfg["image_size"].lower().split("x")]
    except ValueError:
        raise ConfigError(f"image_size={cfg['image_size']!r}: expected HxW, e.g. 120x160") from None
    cams = [c for c in cfg["cameras"].split(",") if c]
    spec = robot_spec(cfg["task"], cfg["obs"], cams, size, fingerprint=cfg["fingerprint"])
    out = Path(cfg["out"] or f"runs/robot/robot_{time.strftime('%Y%m%d_%H%M%S')}.json")
    client = RobotClient(cfg["server"], spec, token=_token(cfg["token"]), horizon=cfg["h"], window=cfg["window"],
                         injected_latency=cfg["injected_latency"], retry_after_s=cfg["retry_after"],
                         deadline_s=cfg["deadline"], connect_timeout_s=cfg["connect_timeout"])
    seeds = eval_seeds(cfg["seed"], cfg["episodes"])
    env = AlohaEnv(cfg["task"], cfg["obs"], cameras=cams or ("top",), image_size=tuple(size))
    episodes, interrupted = [], False

    def result() -> dict:
        k, n = sum(e["success"] for e in episodes), len(episodes)
        lo, hi = wilson_interval(k, n)
        delays = [d for e in episodes for d in e["measured_delays"]]
        hello = client.hello
        row = {"task": cfg["task"], "variant": "serve+robot", "policy": hello.policy_type if hello else None,
               "method": hello.method if hello else None,
               "d": int(round(float(sorted(delays)[len(delays) // 2]))) if delays else None,
               "d_mean": sum(delays) / len(delays) if delays else None, "h": client._horizon or
               (client.horizon if hello else None), "injected_latency_s": cfg["injected_latency"],
               "success": k / n if n else None, "ci_low": lo, "ci_high": hi, "episodes": n,
               "seeds": {"first": seeds[0], "count": n} if n else None,
               "starved": sum(e["starved"] for e in episodes), "late": sum(e["late"] for e in episodes),
               "overruns": sum(e["overruns"] for e in episodes)}
        return {"command": "remac-ft robot " + " ".join(argv or []), "server": cfg["server"],
                "fingerprint": client.fingerprint, "rows": [row], "episodes": episodes,
                "interrupted": interrupted}

    try:
        for i, seed in enumerate(seeds):
            robot = SimRobot(env, seed)
            try:
                dlog = client.run(robot, cfg["episode_len"], seed=seed)
            except Refused as ex:
                raise DeployError(str(ex)) from None
            except ServerUnavailable as ex:
                raise DeployError(str(ex)) from None
            s = dlog.summary()
            ep = {"seed": seed, "success": bool(robot.success), "return": float(sum(robot.rewards)), **s}
            episodes.append(ep)
            md = s["measured_delays"]
            log(f"episode {i + 1}/{len(seeds)} seed {seed}: success={int(ep['success'])} "
                f"delays mean {s['mean_delay'] if s['mean_delay'] is None else round(s['mean_delay'], 2)} "
                f"[{min(md) if md else '-'}..{max(md) if md else '-'}] latency p50 {s['latency_ms_p50']:.1f} ms "
                f"(server compute {s['compute_ms_p50']:.1f} ms) starved {s['starved']} late {s['late']} "
                f"overruns {s['overruns']} outages {len(s['faults'])}")
    except KeyboardInterrupt:
        interrupted = True
        log(f"interrupted after {len(episodes)} episodes")
    finally:
        client.close()
        env.close()
        res = result()
        write_json(out, res)
    r = res["rows"][0]
    if r["episodes"]:
        log(f"{r['method']}: success {r['success']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}] over "
            f"{r['episodes']} episodes, median measured delay {r['d']} ticks, starved {r['starved']}, "
            f"late {r['late']} -> {out}")
    return res


def cmd_robot(args: list[str]) -> int:
    cfg = parse(args, ROBOT_KEYS, "robot")
    if cfg["episodes"] < 1 or cfg["episode_len"] < 1:
        raise ConfigError("episodes= and episode_len= must be >= 1")
    if cfg["task"] not in ("transfer_cube", "insertion"):
        raise ConfigError(f"task={cfg['task']!r} is unknown; valid: transfer_cube, insertion")
    if cfg["obs"] not in ("state", "state_noqvel", "qpos", "pixels"):
        raise ConfigError(f"obs={cfg['obs']!r} is unknown; valid: state, state_noqvel, qpos, pixels")
    if cfg["injected_latency"] < 0:
        raise ConfigError("injected_latency= must be >= 0 (seconds)")
    _need_grpc()
    res = run_robot(cfg, args)
    return 130 if res["interrupted"] else 0
