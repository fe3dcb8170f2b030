"""The robot side of ``remac-ft serve``: a fixed-rate control loop fed by a remote policy.

It is ``execution.realtime``'s protocol over the network: one action per tick from the
current chunk, a query every h ticks once the previous chunk has arrived, each query
carrying the observation, the prefix (the current chunk's remaining actions, which the
robot executes while the new chunk is computed) and the delay estimate (``WindowMax`` of
the measured delays); the reply is spliced in at the first tick at or after its arrival,
at entry (that tick - query tick) = the measured delay. The robot is the same two-method
``Robot`` interface, so ``SimRobot`` or a hardware driver plugs in unchanged.

Why its own loop rather than ``RealtimeRunner``: a networked policy fails in ways an
in-process one does not, and the loop must keep ticking through them. The clock
(``execution.clock.TickClock``) and the prefix (``realtime.held_prefix``) are shared.

* A failed or unanswered call (server killed, stalled, network down; a chunk the server
  refused to send because it was not finite or out of range; an observation refused as
  out of range -- the last two marked ``x-remac-fault`` in the trailing metadata) never
  stops the loop: the robot executes the current chunk to its end and then *holds the last action*
  (counted as ``starved``); the client retries with exponential backoff (``backoff``),
  re-handshakes when the server no longer knows the session (it restarted), and resumes
  with the next chunk that arrives. Each outage is logged: first failed tick, the tick the
  next chunk was used, the ticks held, the seconds to recover.
* A query unanswered after ``retry_after_s`` is re-sent with a fresh observation while the
  old call stays open (up to ``max_outstanding``); a reply for an observation older than
  the chunk being executed, or whose entries are all in the past, is a *late chunk*:
  discarded, never executed (``late``).
* ``injected_latency`` (seconds, or a callable query number -> seconds) delays each
  reply's availability, emulating a slower model or a longer network hop.
* While a session is open a background thread sends ``Keepalive`` every
  ``session_idle_s / 4`` (the server closes a session without traffic after
  ``session_idle_s``), so a robot that is holding or paused keeps its slot.
"""

from __future__ import annotations

import math
import threading
import time
import weakref
from dataclasses import dataclass, field
from typing import Callable

import grpc
import numpy as np

from remac_ft.deploy import policy_pb2 as pb
from remac_ft.deploy import policy_pb2_grpc as pb_grpc
from remac_ft.deploy.server import FAULT_KEY, TOKEN_KEY
from remac_ft.deploy.wire import DEFAULT_MAX_MESSAGE_BYTES, PROTOCOL, WireError, decode, encode
from remac_ft.execution.clock import TickClock
from remac_ft.execution.delays import WindowMax
from remac_ft.execution.realtime import RealtimeLog, Robot, held_prefix


class Refused(ValueError):
    """The server refused this robot (mismatch, wrong token, busy): not worth retrying."""


class ServerUnavailable(RuntimeError):
    """No chunk could be had from the server within the connect timeout."""


@dataclass
class DeployLog(RealtimeLog):
    late: int = 0                 # replies discarded: older than the executing chunk, or all in the past
    superseded: int = 0           # the server skipped a query because a newer one was waiting
    retries: int = 0              # queries re-sent after retry_after_s without an answer
    errors: list = field(default_factory=list)   # (tick, message) of failed calls
    faults: list = field(default_factory=list)   # outages: start/end tick, ticks held, recover_s
    sent: list = field(default_factory=list)     # what each query carried (tick, delay, prefix_len, horizon)

    def summary(self) -> dict:
        lat = [q["latency_s"] for q in self.queries]
        comp = [q["compute_s"] for q in self.queries]
        return {"chunks": len(self.queries), "measured_delays": self.measured_delays,
                "mean_delay": float(np.mean(self.measured_delays)) if self.measured_delays else None,
                "starved": self.starved, "overruns": self.overruns, "late": self.late,
                "superseded": self.superseded, "retries": self.retries, "errors": len(self.errors),
                "faults": self.faults,
                "latency_ms_p50": 1e3 * float(np.median(lat)) if lat else None,
                "compute_ms_p50": 1e3 * float(np.median(comp)) if comp else None}


def robot_spec(task: str, obs_mode: str = "state", cameras=(), image_size=(), *, chunk_size: int = 0,
               fingerprint: str = "", dt: float | None = None) -> pb.RobotSpec:
    """The spec of an ALOHA robot (real or simulated) for the handshake."""
    from remac_ft.envs.aloha import ACTION_DIM, DT, state_dim
    from remac_ft.deploy.wire import state_layout

    pixels = obs_mode == "pixels"
    return pb.RobotSpec(action_dim=ACTION_DIM, state_dim=state_dim(task, obs_mode),
                        state_layout=state_layout(task, obs_mode), control_period_s=float(DT if dt is None else dt),
                        cameras=list(cameras) if pixels else [], image_size=list(image_size) if pixels else [],
                        chunk_size=int(chunk_size), fingerprint=fingerprint)


def _status(ex: BaseException) -> tuple[grpc.StatusCode | None, str]:
    if isinstance(ex, grpc.RpcError):
        return ex.code(), ex.details() or str(ex.code())
    return None, repr(ex)


def _fault(ex: BaseException) -> str | None:
    """The server's ``x-remac-fault`` mark of a refusal that is an outage, not a refusal of
    the robot: "chunk" (the chunk was not sent) or "observation" (out of range)."""
    try:
        return dict(ex.trailing_metadata() or ()).get(FAULT_KEY)
    except Exception:  # not a call error, or no metadata
        return None


def _keepalive(ref, closing: threading.Event) -> None:
    """Keep the client's open session's slot while its loop holds, pauses or waits (the tick
    loop learns of outages from its own calls; a failed ping is only skipped). Holds the
    client weakly: a client dropped without ``close()`` stops pinging."""
    while True:
        c = ref()
        if c is None:
            return
        idle = float(c.hello.session_idle_s) if c.hello is not None else 0.0
        del c
        if closing.wait(max(0.2, idle / 4) if idle > 0 else 1.0):
            return
        c = ref()
        if c is None:
            return
        hello, stub, meta = c.hello, c.stub, c.metadata
        del c
        if hello is None or not hello.session_idle_s:  # none open, or a server without idle expiry
            continue
        try:
            stub.Keepalive(pb.KeepaliveRequest(session_id=hello.session_id),
                           timeout=max(0.2, hello.session_idle_s / 4), metadata=meta)
        except grpc.RpcError:
            continue
        except ValueError:  # the channel was closed
            return


class RobotClient:
    def __init__(self, address: str, spec: pb.RobotSpec, *, token: str | None = None,
                 horizon: int | None = None, window: int = 5,
                 injected_latency: float | Callable[[int], float] = 0.0, retry_after_s: float = 0.5,
                 deadline_s: float = 5.0, backoff: tuple[float, float] = (0.05, 0.5), max_outstanding: int = 3,
                 connect_timeout_s: float = 30.0, max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
                 client_name: str = "remac-ft robot"):
        self.address, self.spec = address, spec
        self.dt = float(spec.control_period_s)
        self.metadata = ((TOKEN_KEY, token),) if token else ()
        self.window_size = int(window)
        self.injected = injected_latency
        self.retry_after, self.deadline = float(retry_after_s), float(deadline_s)
        self.backoff0, self.backoff_max = float(backoff[0]), float(backoff[1])
        self.max_outstanding = int(max_outstanding)
        self.connect_timeout = float(connect_timeout_s)
        self.client_name = client_name
        self._horizon = horizon
        opts = [("grpc.max_receive_message_length", int(max_message_bytes)),
                ("grpc.max_send_message_length", int(max_message_bytes)),
                # reconnect quickly after the server comes back (gRPC's default waits up to 120 s)
                ("grpc.initial_reconnect_backoff_ms", 50), ("grpc.min_reconnect_backoff_ms", 50),
                ("grpc.max_reconnect_backoff_ms", int(1000 * self.backoff_max)),
                ("grpc.enable_retries", 0)]
        self.channel = grpc.insecure_channel(address, options=opts)
        self.stub = pb_grpc.PolicyServiceStub(self.channel)
        self.hello: pb.HelloReply | None = None
        self.log: DeployLog | None = None  # the running episode's log (readable while it runs)
        self.fingerprint: str | None = None
        self.seed = 0
        self._closing = threading.Event()
        self._pinger: threading.Thread | None = None

    # ------------------------------------------------------------------------------ session
    @property
    def chunk_size(self) -> int:
        return int(self.hello.chunk_size)

    @property
    def horizon(self) -> int:
        return int(self._horizon or max(1, self.chunk_size // 2))

    def _hello_request(self) -> pb.HelloRequest:
        return pb.HelloRequest(protocol=PROTOCOL, robot=self.spec, seed=int(self.seed), client=self.client_name)

    def _accept(self, reply: pb.HelloReply) -> None:
        if self.fingerprint is not None and reply.fingerprint != self.fingerprint:
            raise Refused(f"the server came back with another policy (fingerprint {reply.fingerprint}, "
                          f"was {self.fingerprint}); refusing to mix policies within a run")
        if self._horizon is not None and not 1 <= self._horizon <= reply.chunk_size:
            raise Refused(f"horizon={self._horizon} is not in [1, P={reply.chunk_size}] of the served policy")
        self.hello, self.fingerprint = reply, reply.fingerprint
        if self._pinger is None and not self._closing.is_set():
            self._pinger = threading.Thread(target=_keepalive, args=(weakref.ref(self), self._closing),
                                            name="remac-keepalive", daemon=True)
            self._pinger.start()

    def connect(self, seed: int = 0, timeout_s: float | None = None) -> pb.HelloReply:
        """Handshake (waiting up to ``timeout_s`` for the server to be up)."""
        self.seed = int(seed)
        timeout = self.connect_timeout if timeout_s is None else float(timeout_s)
        try:
            reply = self.stub.Handshake(self._hello_request(), timeout=timeout, wait_for_ready=True,
                                        metadata=self.metadata)
        except grpc.RpcError as ex:
            code, msg = _status(ex)
            if code in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED):
                raise ServerUnavailable(f"no policy server at {self.address} within {timeout:g} s ({msg}); "
                                        "start one with `remac-ft serve ckpt=RUN`") from None
            raise Refused(f"server {self.address} refused the robot: {msg}") from None
        self._accept(reply)
        return reply

    def bye(self) -> None:
        if self.hello is not None:
            try:
                self.stub.Bye(pb.ByeRequest(session_id=self.hello.session_id), timeout=1.0, metadata=self.metadata)
            except grpc.RpcError:
                pass

    def close(self) -> None:
        self._closing.set()
        self.bye()
        self.channel.close()

    # ------------------------------------------------------------------------------ queries
    def _request(self, tick: int, obs: dict, prefix, plen: int, est: int, horizon: int) -> pb.ChunkRequest:
        req = pb.ChunkRequest(session_id=self.hello.session_id, tick=int(tick), state=encode(obs["state"]),
                              prefix_len=int(plen), delay=int(est), horizon=int(horizon))
        if obs.get("images") is not None:
            req.images.CopyFrom(encode(obs["images"], "uint8"))
        if prefix is not None:
            req.prefix.CopyFrom(encode(prefix))
        return req

    def _injected(self, n: int) -> float:
        return float(self.injected(n) if callable(self.injected) else self.injected)

    def _send(self, req: pb.ChunkRequest, n: int) -> dict:
        call = {"tick": int(req.tick), "sent": time.perf_counter(), "done": None, "n": n}
        # wait_for_ready: while the server is down the call waits for the channel to reconnect
        # (up to the deadline) instead of failing at once, so it goes out the moment it is back
        fut = self.stub.Predict.future(req, timeout=self.deadline, metadata=self.metadata, wait_for_ready=True)

        def stamp(_f, c=call):
            c["done"] = time.perf_counter()

        fut.add_done_callback(stamp)
        call["future"] = fut
        return call

    def _first_chunk(self, obs: dict, log: DeployLog):
        """The episode's first chunk, before the clock starts (retrying while the server is down)."""
        give_up = time.perf_counter() + self.connect_timeout
        wait = self.backoff0
        while True:
            if self.hello is None:
                self.connect(self.seed, max(0.1, give_up - time.perf_counter()))
            t0 = time.perf_counter()
            try:
                reply = self.stub.Predict(self._request(0, obs, None, 0, 0, self.horizon),
                                          timeout=max(0.1, give_up - t0), metadata=self.metadata)
                break
            except grpc.RpcError as ex:
                code, msg = _status(ex)
                log.errors.append((0, msg))
                if code == grpc.StatusCode.FAILED_PRECONDITION:
                    self.hello = None  # the server restarted: new session
                elif code not in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED) and not _fault(ex):
                    raise Refused(f"the server refused the first query: {msg}") from None
                if time.perf_counter() + wait > give_up:
                    raise ServerUnavailable(f"no chunk from {self.address} within {self.connect_timeout:g} s "
                                            f"(last error: {msg})") from None
                time.sleep(wait)
                wait = min(2 * wait, self.backoff_max)
        chunk = decode(reply.chunk, "chunk", shape=(self.chunk_size, self.spec.action_dim))
        extra = self._injected(0)
        if extra > 0:
            time.sleep(extra)
        latency = time.perf_counter() - t0
        return chunk, latency, reply.compute_s

    # ------------------------------------------------------------------------------ the loop
    def run(self, robot: Robot, steps: int, seed: int = 0, stop: threading.Event | None = None) -> DeployLog:
        """Drive ``robot`` for ``steps`` ticks; ``seed`` seeds the server's sampling noise for
        this episode (a fresh session)."""
        if self.hello is None or int(seed) != self.seed:
            self.bye()
            self.connect(seed)
        p, h, dt = self.chunk_size, self.horizon, self.dt
        log = self.log = DeployLog()
        window = WindowMax(self.window_size)
        chunk, latency, compute = self._first_chunk(robot.get_observation(), log)
        window.observe(math.ceil(latency / dt))
        log.queries.append({"tick": 0, "used": 0, "delay": 0, "estimate": 0, "latency_s": latency,
                            "compute_s": compute})
        cur, cur_offset, cur_id, last = chunk, 0, 0, chunk[0]
        calls: list[dict] = []        # open calls, oldest first
        ready: list[tuple] = []       # (available_at, tick, chunk, est, latency, compute)
        next_query, retry_at, wait = h, 0.0, self.backoff0
        outage: dict | None = None
        handshake = None
        n_sent, last_sent = 1, 0.0
        clock = TickClock(dt)
        start = clock.start()
        for t in range(int(steps)):
            if stop is not None and stop.is_set():
                break
            tick_time, overrun = clock.wait(t)
            log.overruns += overrun
            now = time.perf_counter()

            # collect finished calls
            for c in [c for c in calls if c["future"].done()]:
                calls.remove(c)
                try:
                    reply = c["future"].result()
                except grpc.RpcError as ex:
                    code, msg = _status(ex)
                    log.errors.append((t, msg))
                    if code in (grpc.StatusCode.UNAUTHENTICATED, grpc.StatusCode.PERMISSION_DENIED) or (
                            code == grpc.StatusCode.INVALID_ARGUMENT and not _fault(ex)):
                        raise Refused(f"the server refused a query: {msg}") from None
                    if outage is None:
                        outage = {"start_tick": t, "start_s": now - start, "start_wall": time.time(), "error": msg}
                    if code == grpc.StatusCode.FAILED_PRECONDITION:
                        self.hello = None  # unknown session: the server restarted; handshake at once
                    else:
                        retry_at, wait = now + wait, min(2 * wait, self.backoff_max)
                    continue
                if reply.superseded:
                    log.superseded += 1
                    continue
                try:
                    arr = decode(reply.chunk, "chunk", shape=(p, self.spec.action_dim))
                except WireError as ex:
                    log.errors.append((t, f"bad reply: {ex}"))
                    continue
                avail = (c["done"] or now) + self._injected(c["n"])
                ready.append((avail, int(reply.tick), arr, int(reply.delay), avail - c["sent"], reply.compute_s))

            # a handshake in flight after a restart
            if handshake is not None and handshake.done():
                try:
                    self._accept(handshake.result())
                except grpc.RpcError as ex:
                    code, msg = _status(ex)
                    log.errors.append((t, f"handshake: {msg}"))
                    if code not in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED):
                        raise Refused(f"the restarted server refused the robot: {msg}") from None
                    retry_at, wait = now + wait, min(2 * wait, self.backoff_max)
                handshake = None
            if self.hello is None and handshake is None and now >= retry_at:
                handshake = self.stub.Handshake.future(self._hello_request(), timeout=self.deadline,
                                                       metadata=self.metadata, wait_for_ready=True)

            # splice in the newest chunk that has arrived by this tick; discard late ones
            arrived = sorted([r for r in ready if r[0] <= tick_time], key=lambda r: r[1])
            ready = [r for r in ready if r[0] > tick_time]
            for _, q_tick, arr, est, lat, comp in arrived:
                if q_tick <= cur_offset or t - q_tick >= p:
                    log.late += 1
                    continue
                d = t - q_tick
                window.observe(d)
                cur, cur_offset, cur_id = arr, q_tick, cur_id + 1
                log.queries.append({"tick": q_tick, "used": t, "delay": d, "estimate": est, "latency_s": lat,
                                    "compute_s": comp})
                if outage is not None:
                    outage.update(end_tick=t, end_wall=time.time(), recover_s=(now - start) - outage["start_s"])
                    log.faults.append(outage)
                    outage = None
                wait = self.backoff0
            # everything older than the executing chunk is moot
            for c in [c for c in calls if c["tick"] <= cur_offset]:
                c["future"].cancel()
                calls.remove(c)

            # query: on schedule once the last one is answered, or again when it is overdue
            pending = len(calls) + len(ready)  # sent, not yet usable (in the server or "in the network")
            overdue = pending and now - last_sent > self.retry_after
            if (self.hello is not None and now >= retry_at and t >= next_query
                    and (not pending or (overdue and pending < self.max_outstanding))):
                if pending:
                    log.retries += 1
                    if outage is None:
                        outage = {"start_tick": t, "start_s": now - start, "start_wall": time.time(),
                                  "error": "no reply (server stalled?)"}
                s = t - cur_offset
                prefix, plen = held_prefix(cur, s)
                est = min(window.estimate(), max(plen, 0)) if prefix is not None else 0
                hz = min(max(s, 1), p)
                req = self._request(t, robot.get_observation(), prefix, max(plen, 0), est, hz)
                log.sent.append({"tick": t, "delay": est, "prefix_len": max(plen, 0), "horizon": hz,
                                 "prefix": prefix})
                calls.append(self._send(req, n_sent))
                last_sent = calls[-1]["sent"]
                n_sent += 1
                if not pending:
                    next_query = t + h

            j = t - cur_offset
            if j < p:
                last = cur[j]
            else:
                log.starved += 1
            robot.send_action(last)
            log.actions.append(np.array(last))
            log.chunk_ids.append(cur_id)
        for c in calls:
            c["future"].cancel()
        if handshake is not None:
            handshake.cancel()
        if outage is not None:
            outage.update(end_tick=None, end_wall=None, recover_s=None)
            log.faults.append(outage)
        for f in log.faults:
            end = f["end_tick"] if f["end_tick"] is not None else int(steps)
            f["ticks_held"] = sum(1 for k in range(f["start_tick"], end) if k - _offset_at(log, k) >= p)
        return log


def _offset_at(log: DeployLog, k: int) -> int:
    """The query tick of the chunk executed at tick k."""
    return log.queries[log.chunk_ids[k]]["tick"] if k < len(log.chunk_ids) else 0
