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
    "session_idle_s": (float, 5.0), "max_tick_step": (int, 100_000),
    "max_input_z": (float, 1e4), "max_action_z": (float, 100.0), "vlash_from": (int, None),
    "min_delay": (int, None),
}
ROBOT_KEYS = {
    "server": (str, "127.0.0.1:50051"), "task": (str, "transfer_cube"), "obs": (str, "state"),
    "episodes": (int, 1), "seed": (int, 0), "h": (int, None), "injected_latency": (float, 0.0),
    "window": (int, 40), "quantile": (float, 0.95), "rank": (str, "predictive"), "carry": (bool, True),
    "cold_start": (int, 1), "adaptive": (bool, True), "margin": (int, 1), "inflight": (str, "auto"),
    "token": (str, None), "out": (str, None),
    "episode_len": (int, 400),
    "retry_after": (float, 0.5), "deadline": (float, 5.0), "connect_timeout": (float, 30.0),
    "fingerprint": (str, ""), "cameras": (str, "top"), "image_size": (str, "120x160"),
    "action_noise_std": (float, 0.0), "method": (str, None), "ckpt": (str, None),
}

SERVE_HELP = """\
usage: remac-ft serve ckpt=RUN [method=remac] [host=127.0.0.1] [port=50051] [key=value ...]

Serve a policy over gRPC for `remac-ft robot` (or your own RobotClient): chunk requests
carry the observation, the prefix and the delay estimate, and are answered with the same
execution strategies as `remac-ft eval`, one model call at a time, each reply with the
server's compute time. Binds loopback unless host= says otherwise (no TLS: use a trusted
network). Ctrl-C stops it cleanly. It never sends a chunk that is not finite or is outside
max_action_z training standard deviations (the robot holds its last action and asks
again), refuses malformed or absurd requests with a message, and closes a session that
sends no traffic for session_idle_s (what it refuses: docs/results/deploy.md).

keys:
  ckpt=RUN              run directory (base/, remac/), REMAC output dir, or a (merged) checkpoint
  method=NAME           naive | rtc | remac | remac+rtc | remac+naive | bid | remac+bid | ttrtc
                        (A2C2's a2c2 | remac+a2c2 | ttrtc+a2c2 run their head in `remac-ft robot`)
  host=127.0.0.1        address to bind (0.0.0.0: every interface, an explicit choice)
  port=50051            TCP port (0: pick a free one, printed at start)
  token=SECRET          shared token every call must carry; prefer $REMAC_FT_TOKEN: a token=
                        on the command line is visible to every user of the machine (ps)
  num_steps=N           sampling steps (default: the run's sampling.num_steps)
  vlash_from=N          method=vlash: queries with a delay below N are answered by the base
                        (default: the run's eval.vlash_from, else 0: VLASH's finetune everywhere)
  min_delay=N           a query with a prefix is told at least delay N, at most the rows it holds
                        (the robot still splices at the measured delay: an early reply runs as if
                        it came at N); the official preset: min_delay=7, the whole overlap held
                        (default: the run's eval.min_delay, else 0)
  max_sessions=4        robots served at once; more are refused with a clear message
  session_idle_s=5      a session without a query or keepalive this long is closed (its slot freed)
  max_tick_step=100000  a query's tick may be at most this far beyond the session's newest
  max_input_z=1e4       refuse a state/prefix entry further than this many training std from the mean
  max_action_z=100      never send a chunk entry further than this (0: only the finiteness check)
  max_message_bytes=N   largest request accepted (default 16 MiB)
  device=cpu            torch device;  threads=1  torch intra-op threads

examples:
  remac-ft serve ckpt=runs/flow_transfer_cube method=remac
  REMAC_FT_TOKEN=s3cret remac-ft serve ckpt=runs/flow_transfer_cube method=rtc port=50052
"""

ROBOT_HELP = """\
usage: remac-ft robot server=HOST:PORT task=transfer_cube episodes=N [injected_latency=0.075] [key=value ...]

Drive the ALOHA simulator on wall-clock time (one action per 0.02 s tick) from a policy
served by `remac-ft serve`: the client queues the chunk's actions, queries every h ticks
(sooner when the recent delays would let the chunk run out) with the observation, the
prefix and the delay estimate (the `quantile` of the last `window` measured delays, the
first `cold_start` queries left out, never more than the chunk's remaining actions),
splices each reply in at the tick it arrives for, holds the last action when the chunk
runs out or the server is gone and reconnects when it is back. Prints per episode the
success, the measured delays, underestimates, starved ticks (last action held), late
chunks (discarded) and outages; writes everything to out= (JSON), with every query's
delay trace (`remac-ft eval delay_model=replay trace=FILE` replays it). Ctrl-C stops
after the current tick and writes what was done (exit 130); a second Ctrl-C aborts.

keys:
  server=127.0.0.1:50051  the policy server
  task=transfer_cube      transfer_cube | insertion | transfer_cube_moving;  obs=state|state_noqvel|qpos|pixels
  episodes=1              episodes, on the evaluation seeds of seed= (never a training placement)
  seed=0                  evaluation seed block (remac_ft/seeds.py)
  h=N                     query every h ticks (default P/2)
  injected_latency=0.0    seconds added to every reply (0.075, 0.150: the paper's injections)
  window=40 quantile=0.95 delay estimate = that quantile of the last `window` measured delays
  rank=predictive         as a prediction bound (the ceil(q (n + 1))-th smallest of n: the next
                          delay exceeds it at most 1 - q of the time); empirical: the window's
                          own quantile (exceeded more often; the rule before issue 29's fix)
  carry=true              each episode continues from the delays the last one measured (false:
                          a fresh estimate every episode, the cold start excluded each time)
  cold_start=1            first measured delays kept out of the estimate (warm-up spikes)
  adaptive=true margin=1  query early enough that the reply is due before the chunk runs out
                          (h shortened to P - recent max delay - margin); false: every h ticks
  inflight=auto           queries unanswered at once; 3: pipelined (the next query goes out on
                          schedule whatever the last delay, the server chaining its prefix onto
                          the chunks it sent): two long delays in a row no longer empty the
                          chunk, but a query may then see d > h (docs/results/realtime.md);
                          auto: 3 for a served vlash or rtc (measured free); 2 for remac or ttrtc
                          while the delay estimate is within the finetune's trained q_max (the
                          handshake's), spaced P - recent max, else one (they lose where the
                          delay passes q_max or the interval shortens); 1 for every other method
  token=SECRET            the server's token; prefer $REMAC_FT_TOKEN (token= shows in ps)
  fingerprint=HEX         refuse a server whose policy fingerprint differs
  episode_len=400         ticks per episode
  retry_after=0.5         re-send a query unanswered for this long (s); deadline=5.0 per call
  connect_timeout=30      seconds to wait for the server at the start of an episode
  out=FILE.json           results file (default runs/robot/robot_<time>.json)
  cameras=top image_size=120x160   pixel policies only
  action_noise_std=0.0    Gaussian noise on executed actions (the eval's stream for the same seed)
  method=a2c2 ckpt=RUN    A2C2 (a2c2 | remac+a2c2 | ttrtc+a2c2): correct every tick's action in this loop
                          with the head RUN/a2c2/<policy>; the server must serve the policy it was
                          trained on (fingerprint) with method naive | remac | ttrtc

examples:
  remac-ft robot server=127.0.0.1:50051 task=transfer_cube episodes=20
  remac-ft robot server=127.0.0.1:50051 method=a2c2 ckpt=runs/flow_transfer_cube episodes=20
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
        if kind is bool:
            if v.lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise ConfigError(f"{k}={v!r} is not a boolean (true or false)")
            out[k] = v.lower() in ("true", "1", "yes")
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
    import math

    for key in ("session_idle_s", "max_input_z", "max_action_z"):
        if not (math.isfinite(cfg[key]) and cfg[key] >= 0) or (key != "max_action_z" and cfg[key] == 0):
            raise ConfigError(f"{key}={cfg[key]} must be a finite number > 0"
                              + (" (0: only the finiteness check)" if key == "max_action_z" else ""))
    if cfg["max_tick_step"] < 1 or cfg["max_sessions"] < 1:
        raise ConfigError("max_tick_step= and max_sessions= must be >= 1")
    _need_grpc()
    import torch

    from remac_ft.deploy.pauses import freeze_heap
    from remac_ft.deploy.server import LOOPBACK, PolicyServer, load_served
    from remac_ft.execution.strategies import A2C2_METHODS, STRATEGIES, MissingPolicy, NotApplicable

    if cfg["method"] in A2C2_METHODS:
        raise ConfigError(
            f"method={cfg['method']} is not served: A2C2's head corrects every tick's action from that tick's "
            f"observation, so it runs beside the control loop, not behind a network round trip per tick: serve "
            f"its chunks with `remac-ft serve ckpt={cfg['ckpt']} method={A2C2_METHODS[cfg['method']]}` and run the "
            f"head in `remac-ft robot method={cfg['method']} ckpt={cfg['ckpt']} ...`")
    if cfg["method"] not in STRATEGIES:
        raise ConfigError(f"method={cfg['method']!r} is unknown; valid: {', '.join(STRATEGIES)}")
    torch.set_num_threads(max(1, cfg["threads"]))
    try:
        if cfg["vlash_from"] is not None and cfg["vlash_from"] < 0:
            raise ConfigError(f"vlash_from={cfg['vlash_from']}: the smallest delay (ticks) VLASH's finetune "
                              "answers, >= 0")
        if cfg["min_delay"] is not None and cfg["min_delay"] < 0:
            raise ConfigError(f"min_delay={cfg['min_delay']}: the smallest delay (ticks) a query is told, >= 0")
        served = load_served(cfg["ckpt"], cfg["method"], device=cfg["device"], num_steps=cfg["num_steps"],
                             max_input_z=cfg["max_input_z"], max_action_z=cfg["max_action_z"] or None,
                             vlash_from=cfg["vlash_from"], min_delay=cfg["min_delay"])
    except (MissingPolicy, NotApplicable) as ex:
        raise DeployError(str(ex)) from None
    try:
        server = PolicyServer(served, cfg["host"], cfg["port"], token=_token(cfg["token"]),
                              max_sessions=cfg["max_sessions"], max_message_bytes=cfg["max_message_bytes"],
                              session_idle_s=cfg["session_idle_s"], max_tick_step=cfg["max_tick_step"])
    except (OSError, RuntimeError) as ex:
        raise DeployError(f"cannot listen on {cfg['host']}:{cfg['port']}: {ex}") from None
    # the loaded heap out of the collector's scans: a full collection of it is 13 ticks (deploy.pauses)
    frozen = freeze_heap()
    server.servicer.gc_pauses.reset()  # the serving's collections, not the freeze's own
    pol = served.strategy.runner.policy
    gate = getattr(served.strategy, "vlash_from", 0)
    floor = getattr(served.strategy, "min_delay", 0)
    print(f"[remac-ft serve] {served.strategy.name}{f' (the base below d = {gate})' if gate else ''}"
          f"{f' (told d >= {floor})' if floor else ''} on "
          f"{pol.policy_type} (P={served.strategy.chunk_size}, "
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
    sv = server.servicer
    gcp = sv.gc_pauses
    print(f"[remac-ft serve] stopped ({sv.requests} requests, {sv.errors} errors, {sv.refused_chunks} chunks "
          f"refused, {server.gate.refused} unauthenticated calls, {sv.sessions.expired} idle sessions closed; "
          f"{sv.slow.summary()}; {gcp.count} collections, the longest {1000 * gcp.longest_s:.1f} ms, "
          f"{frozen} objects frozen)", flush=True)
    return 0


def _robot_head(cfg: dict):
    """A2C2's head for ``method=`` (None without one); the checks that need no server."""
    if cfg["method"] is None:
        if cfg["ckpt"] is not None:
            raise ConfigError("ckpt= is the run holding the A2C2 head of method=a2c2|remac+a2c2|ttrtc+a2c2; "
                              "give the method too (without one the server's method runs unchanged)")
        return None
    from remac_ft.checkpoint import CheckpointError
    from remac_ft.execution.strategies import A2C2_METHODS

    if cfg["method"] not in A2C2_METHODS:
        raise ConfigError(f"method={cfg['method']!r}: `remac-ft robot` runs only A2C2's head "
                          f"({', '.join(A2C2_METHODS)}); "
                          f"every other method is the server's (`remac-ft serve ckpt=RUN method={cfg['method']}`)")
    if not cfg["ckpt"]:
        raise ConfigError(f"method={cfg['method']} needs ckpt=RUN, the run holding its head (RUN/a2c2/<policy>)")
    from remac_ft.a2c2.robot import load_robot_head

    try:
        head = load_robot_head(cfg["ckpt"], cfg["method"])
    except CheckpointError as ex:
        raise DeployError(str(ex)) from None
    if cfg["fingerprint"] and cfg["fingerprint"] != head.fingerprint:
        raise ConfigError(f"fingerprint={cfg['fingerprint']} pins another policy than the one the head {head.path} was "
                          f"trained on ({head.fingerprint}); drop fingerprint= (the head pins its own)")
    return head


def run_robot(cfg: dict, argv: list[str] | None = None, log=print, stop: threading.Event | None = None) -> dict:
    """Run ``cfg["episodes"]`` simulated episodes through a server; returns the results dict
    (also written to ``cfg["out"]``). ``stop`` set (Ctrl-C): the running episode ends at its
    next tick, is left out of the results (it is incomplete), and the file is written."""
    from remac_ft.deploy.client import Refused, RobotClient, ServerUnavailable, robot_spec
    from remac_ft.deploy.pauses import freeze_heap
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
    head = _robot_head(cfg)
    out = Path(cfg["out"] or f"runs/robot/robot_{time.strftime('%Y%m%d_%H%M%S')}.json")
    try:
        client = RobotClient(cfg["server"], spec, token=_token(cfg["token"]), horizon=cfg["h"],
                             window=cfg["window"], quantile=cfg["quantile"], cold_start=cfg["cold_start"],
                             rank=cfg["rank"], carry=cfg["carry"], adaptive=cfg["adaptive"], margin=cfg["margin"],
                             inflight=cfg["inflight"],
                             injected_latency=cfg["injected_latency"], retry_after_s=cfg["retry_after"],
                             deadline_s=cfg["deadline"], connect_timeout_s=cfg["connect_timeout"], head=head)
    except ValueError as ex:  # the estimator's settings
        raise ConfigError(f"{ex} (see `remac-ft robot --help`)") from None
    seeds = eval_seeds(cfg["seed"], cfg["episodes"])
    env = AlohaEnv(cfg["task"], cfg["obs"], cameras=cams or ("top",), image_size=tuple(size))
    freeze_heap()  # the simulator's and the head's heap out of the collector's scans (deploy.pauses)
    episodes, interrupted = [], False

    def result() -> dict:
        k, n = sum(e["success"] for e in episodes), len(episodes)
        lo, hi = wilson_interval(k, n)
        delays = [d for e in episodes for d in e["measured_delays"]]
        hello = client.hello
        head_ms = [v for e in episodes for v in e.get("head_ms", ())]
        row = {"task": cfg["task"], "variant": "serve+robot", "policy": hello.policy_type if hello else None,
               "method": head.method if head is not None else (hello.method if hello else None),
               "served_method": hello.method if hello else None,
               "head": str(head.path) if head is not None else None,
               "head_ms_p50": float(sorted(head_ms)[len(head_ms) // 2]) if head_ms else None,
               "head_fallbacks": sum(e.get("head_fallbacks", 0) for e in episodes) if head is not None else None,
               "d": int(round(float(sorted(delays)[len(delays) // 2]))) if delays else None,
               "d_mean": sum(delays) / len(delays) if delays else None, "h": client._horizon or
               (client.horizon if hello else None), "injected_latency_s": cfg["injected_latency"],
               "success": k / n if n else None, "ci_low": lo, "ci_high": hi, "episodes": n,
               "seeds": {"first": seeds[0], "count": n} if n else None,
               "injected_ms": 1e3 * cfg["injected_latency"],
               "starved": sum(e["starved"] for e in episodes), "late": sum(e["late"] for e in episodes),
               "underestimates": sum(e["underestimates"] for e in episodes),
               "queries": sum(e["queries"] for e in episodes),
               "overruns": sum(e["overruns"] for e in episodes)}
        return {"command": "remac-ft robot " + " ".join(argv or []), "server": cfg["server"],
                "fingerprint": client.fingerprint, "rows": [row], "episodes": episodes,
                "interrupted": interrupted}

    try:
        for i, seed in enumerate(seeds):
            robot = SimRobot(env, seed, cfg["action_noise_std"])
            if stop is not None and stop.is_set():
                raise KeyboardInterrupt
            try:
                dlog = client.run(robot, cfg["episode_len"], seed=seed, stop=stop)
            except Refused as ex:
                raise DeployError(str(ex)) from None
            except ServerUnavailable as ex:
                raise DeployError(str(ex)) from None
            if stop is not None and stop.is_set():
                raise KeyboardInterrupt
            s = dlog.summary()
            ep = {"seed": seed, "success": bool(robot.success), "return": float(sum(robot.rewards)), **s}
            episodes.append(ep)
            md = s["measured_delays"]
            log(f"episode {i + 1}/{len(seeds)} seed {seed}: success={int(ep['success'])} "
                f"delays mean {s['mean_delay'] if s['mean_delay'] is None else round(s['mean_delay'], 2)} "
                f"[{min(md) if md else '-'}..{max(md) if md else '-'}] latency p50 {s['latency_ms_p50']:.1f} ms "
                f"(server compute {s['compute_ms_p50']:.1f} ms) underestimates {s['underestimates']}/{s['queries']} "
                f"starved {s['starved']} late {s['late']} "
                f"overruns {s['overruns']} outages {len(s['faults'])}"
                + (f" head p50 {s['head_ms_p50']:.3f} ms fallbacks {s['head_fallbacks']}" if "head_ms" in s else ""))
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
    from remac_ft.envs.aloha import TASKS

    if cfg["task"] not in TASKS:
        raise ConfigError(f"task={cfg['task']!r} is unknown; valid: {', '.join(TASKS)}")
    if cfg["action_noise_std"] < 0:
        raise ConfigError("action_noise_std= must be >= 0")
    if cfg["obs"] not in ("state", "state_noqvel", "qpos", "pixels"):
        raise ConfigError(f"obs={cfg['obs']!r} is unknown; valid: state, state_noqvel, qpos, pixels")
    if cfg["injected_latency"] < 0:
        raise ConfigError("injected_latency= must be >= 0 (seconds)")
    if cfg["margin"] < 0:
        raise ConfigError("margin= must be >= 0 (ticks)")
    if cfg["inflight"] != "auto":
        if not cfg["inflight"].isdigit() or int(cfg["inflight"]) < 1:
            raise ConfigError("inflight= must be auto or >= 1 (queries unanswered at once)")
        cfg["inflight"] = int(cfg["inflight"])
    _need_grpc()
    stop = threading.Event()

    def _stop(signum, frame):  # Ctrl-C / SIGTERM: finish the tick, write the results; again: abort
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    # installed explicitly: a robot started in the background by a script inherits SIGINT
    # ignored, and Ctrl-C (kill -INT) would otherwise do nothing (as for `remac-ft serve`)
    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    if cfg["method"] is not None:
        import torch

        torch.set_num_threads(1)  # the head: batch 1 in the control loop, beside the simulator
    res = run_robot(cfg, args, stop=stop)
    return 130 if res["interrupted"] else 0
