"""The robot side of ``remac-ft serve``: a fixed-rate control loop fed by a remote policy.

It is ``execution.realtime``'s protocol over the network, on the same loop
(``realtime.run_ticks``) and the same queue rules (``execution.schedule.ChunkQueue``: the
prefix padded with the last real action, the delay estimate of
``execution.estimate.DelayEstimator`` under the consumption bound, the splice at
min(measured delay, actions executed), the adaptive schedule); this client is only the
link: gRPC calls, and what a networked policy does that an in-process one does not. The
robot is the same two-method ``Robot`` interface, so ``SimRobot`` or a hardware driver
plugs in unchanged.

* A failed or unanswered call (server killed, stalled, network down; a chunk the server
  refused to send because it was not finite or out of range; an observation refused as
  out of range -- the last two marked ``x-remac-fault`` in the trailing metadata) never
  stops the loop: the robot executes the current chunk to its end and then *holds the last action*
  (counted as ``starved``); the client retries with exponential backoff (``backoff``),
  re-handshakes when the server no longer knows the session (it restarted), and resumes
  with the next chunk that arrives. Each outage is logged: first failed tick, the tick the
  next chunk was used, the ticks held, the seconds to recover.
* ``inflight`` (default "auto": 3 for the methods that take pipelining, VLASH's and RTC; 2
  for the prefix-held finetunes, remac and ttrtc, while the delay estimate is within the
  q_max the handshake names (``ChunkQueue.within``); else 1; ``execution.realtime``'s
  ``AUTO_INFLIGHT`` and ``AUTO_WITHIN``, read from the method the server names in its
  handshake): how many queries may be unanswered at once. Above 1 a query goes out every
  h_eff ticks whether or not the last was answered, naming the oldest unanswered one
  (``chain_tick``): the server builds its prefix from the chunks it sent
  (``execution.chain``), so two long delays in a row no longer empty the chunk.
* A query unanswered after ``retry_after_s`` is re-sent with a fresh observation while the
  old call stays open (up to ``max_outstanding``); a reply for an observation older than
  the chunk being executed is a *late chunk*: discarded, never executed (``late``).
* ``injected_latency`` (seconds, or a callable query number -> seconds) delays each
  reply's availability, emulating a slower model or a longer network hop.
* While a session is open a background thread sends ``Keepalive`` every
  ``session_idle_s / 4`` (the server closes a session without traffic after
  ``session_idle_s``), so a robot that is holding or paused keeps its slot.
* ``head`` (A2C2, ``remac_ft.a2c2.robot.RobotHead``): every tick's action is corrected in
  this loop from that tick's observation (``run_ticks``'s ``correct``); the prefix sent
  with the next query stays the planned rows. A server whose handshake the head refuses
  (another policy's fingerprint, another method) is refused before the first query; a
  corrected action that is not finite is never commanded (the planned one is, counted).
"""

from __future__ import annotations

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
from remac_ft.execution.estimate import DelayEstimator
from remac_ft.execution.realtime import (RealtimeLog, Robot, resolve_inflight, resolve_within, run_ticks,
                                         start_queue)
from remac_ft.execution.schedule import ChunkQueue


class Refused(ValueError):
    """The server refused this robot (mismatch, wrong token, busy): not worth retrying."""


class ServerUnavailable(RuntimeError):
    """No chunk could be had from the server within the connect timeout."""


@dataclass
class DeployLog(RealtimeLog):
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
                "queries": len(self.queries) - 1, "underestimates": self.underestimates,
                "starved": self.starved, "overruns": self.overruns, "late": self.late,
                "superseded": self.superseded, "retries": self.retries, "errors": len(self.errors),
                "faults": self.faults,
                "latency_ms_p50": 1e3 * float(np.median(lat)) if lat else None,
                "compute_ms_p50": 1e3 * float(np.median(comp)) if comp else None,
                "estimator": self.estimator, "trace": self.trace(), **self.head_summary()}

    def head_summary(self) -> dict:
        """A2C2's per-tick head time (ms, every corrected tick) and its non-finite fallbacks."""
        if not self.correct_s:
            return {}
        ms = 1e3 * np.asarray(self.correct_s)
        return {"head_ms": [round(float(v), 4) for v in ms], "head_ms_p50": float(np.median(ms)),
                "head_ms_p95": float(np.quantile(ms, 0.95)), "head_ms_max": float(ms.max()),
                "head_fallbacks": len(self.correct_fallback_ticks),
                "head_fallback_ticks": list(self.correct_fallback_ticks)}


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
                 horizon: int | None = None, window: int = 40, quantile: float = 0.95, cold_start: int = 1,
                 rank: str = "predictive", carry: bool = True,
                 adaptive: bool = True, margin: int = 1, inflight: int | str = "auto",
                 injected_latency: float | Callable[[int], float] = 0.0, retry_after_s: float = 0.5,
                 deadline_s: float = 5.0, backoff: tuple[float, float] = (0.05, 0.5), max_outstanding: int = 3,
                 connect_timeout_s: float = 30.0, max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
                 client_name: str = "remac-ft robot", head=None):
        self.address, self.spec = address, spec
        self.dt = float(spec.control_period_s)
        self.metadata = ((TOKEN_KEY, token),) if token else ()
        self.estimator_kw = {"window": int(window), "quantile": float(quantile), "cold_start": int(cold_start),
                             "rank": str(rank)}
        DelayEstimator(**self.estimator_kw)  # bad settings fail here, before any connection
        self.adaptive, self.margin = bool(adaptive), int(margin)
        resolve_inflight(inflight, "")  # bad settings fail here, before any connection
        self.inflight_arg = inflight
        self.inflight, self.within = 1, None  # resolved from the served method at each handshake (run)
        self.carry, self.carried = bool(carry), None  # the last episode's estimator
        self.injected = injected_latency
        self.retry_after, self.deadline = float(retry_after_s), float(deadline_s)
        self.backoff0, self.backoff_max = float(backoff[0]), float(backoff[1])
        self.max_outstanding = int(max_outstanding)
        self.connect_timeout = float(connect_timeout_s)
        self.client_name = client_name
        self.head = head  # A2C2: .correct(obs, actions, index) and .refusal(hello, spec)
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
        why = self.head.refusal(reply, self.spec) if self.head is not None else None
        if why:
            self._bye(reply)
            raise Refused(why)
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
            self._bye(self.hello)

    def _bye(self, hello: pb.HelloReply) -> None:
        try:
            self.stub.Bye(pb.ByeRequest(session_id=hello.session_id), timeout=1.0, metadata=self.metadata)
        except grpc.RpcError:
            pass

    def close(self) -> None:
        self._closing.set()
        self.bye()
        self.channel.close()

    # ------------------------------------------------------------------------------ queries
    def _request(self, tick: int, obs: dict, prefix, plen: int, est: int, horizon: int,
                 chain: int = 0) -> pb.ChunkRequest:
        req = pb.ChunkRequest(session_id=self.hello.session_id, tick=int(tick), state=encode(obs["state"]),
                              prefix_len=int(plen), delay=int(est), horizon=int(horizon), chain_tick=int(chain))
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
        this episode (a fresh session). The loop is ``execution.realtime.run_ticks``; this
        client is its link (``poll``, ``can_send``, ``send``, ``spliced``)."""
        if self.hello is None or int(seed) != self.seed:
            self.bye()
            self.connect(seed)
        q_max = int(getattr(self.hello, "q_max", 0) or 0)  # the served finetune's trained delays
        self.inflight = resolve_inflight(self.inflight_arg, self.hello.method, q_max)
        self.within = resolve_within(self.inflight_arg, self.hello.method, q_max)
        log = self.log = DeployLog()
        chunk, latency, compute = self._first_chunk(robot.get_observation(), log)
        self.cq = start_queue(log, chunk, latency, self.dt, self.horizon, self.estimator_kw, self.adaptive,
                              self.margin, carried=self.carried, inflight=min(self.inflight, self.chunk_size),
                              within=self.within,
                              compute_s=compute)
        self.carried = self.cq.estimator if self.carry else None  # the next episode continues from its delays
        self._calls: list[dict] = []   # open calls, oldest first
        self._ready: list[tuple] = []  # answered, not yet usable: (available_at, tick, chunk, latency, compute)
        self._retry_at, self._wait = 0.0, self.backoff0
        self._outage: dict | None = None
        self._handshake = None
        self._n_sent, self._last_sent = 1, 0.0
        self._start = time.perf_counter()
        try:
            run_ticks(robot, steps, self.cq, self, self.dt, log, stop,
                      correct=self.head.correct if self.head is not None else None)
        finally:
            for c in self._calls:
                c["future"].cancel()
            if self._handshake is not None:
                self._handshake.cancel()
        if self._outage is not None:
            self._outage.update(end_tick=None, end_wall=None, recover_s=None)
            log.faults.append(self._outage)
        held = np.asarray(log.starved_ticks, dtype=np.int64)
        for f in log.faults:
            end = f["end_tick"] if f["end_tick"] is not None else len(log.actions)
            f["ticks_held"] = int(((held >= f["start_tick"]) & (held < end)).sum())
        return log

    # ------------------------------------------------------------------------------ the link
    def _fail(self, now: float, msg: str) -> None:
        if self._outage is None:
            self._outage = {"start_tick": self._t, "start_s": now - self._start, "start_wall": time.time(),
                            "error": msg}

    def poll(self, t: int, tick_time: float) -> list:
        """Collect finished calls and handshakes; the replies usable by ``tick_time``."""
        log, p = self.log, self.cq.p  # (self.hello is None while the server is restarting)
        now = self._now = time.perf_counter()
        self._t = t
        for c in [c for c in self._calls if c["future"].done()]:
            self._calls.remove(c)
            try:
                reply = c["future"].result()
            except grpc.RpcError as ex:
                code, msg = _status(ex)
                log.errors.append((t, msg))
                self.cq.drop(c["tick"])
                if code in (grpc.StatusCode.UNAUTHENTICATED, grpc.StatusCode.PERMISSION_DENIED) or (
                        code == grpc.StatusCode.INVALID_ARGUMENT and not _fault(ex)):
                    raise Refused(f"the server refused a query: {msg}") from None
                self._fail(now, msg)
                if code == grpc.StatusCode.FAILED_PRECONDITION:
                    self.hello = None  # unknown session: the server restarted; handshake at once
                else:
                    self._retry_at, self._wait = now + self._wait, min(2 * self._wait, self.backoff_max)
                continue
            except grpc.FutureCancelledError:
                self.cq.drop(c["tick"])
                continue
            if reply.superseded:
                log.superseded += 1
                self.cq.drop(c["tick"])
                continue
            try:
                arr = decode(reply.chunk, "chunk", shape=(p, self.spec.action_dim))
            except WireError as ex:
                log.errors.append((t, f"bad reply: {ex}"))
                self.cq.drop(c["tick"])
                continue
            avail = (c["done"] or now) + self._injected(c["n"])
            self._ready.append((avail, int(reply.tick), arr, avail - c["sent"], reply.compute_s))

        # a handshake in flight after a restart
        if self._handshake is not None and self._handshake.done():
            try:
                self._accept(self._handshake.result())
            except grpc.RpcError as ex:
                code, msg = _status(ex)
                log.errors.append((t, f"handshake: {msg}"))
                if code not in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED):
                    raise Refused(f"the restarted server refused the robot: {msg}") from None
                self._retry_at, self._wait = now + self._wait, min(2 * self._wait, self.backoff_max)
            self._handshake = None
        if self.hello is None and self._handshake is None and now >= self._retry_at:
            self._handshake = self.stub.Handshake.future(self._hello_request(), timeout=self.deadline,
                                                         metadata=self.metadata, wait_for_ready=True)
        usable = [r for r in self._ready if r[0] <= tick_time]
        self._ready = [r for r in self._ready if r[0] > tick_time]
        return [(tick, arr, {"latency_s": lat, "compute_s": comp}) for _, tick, arr, lat, comp in usable]

    def can_send(self, t: int, cq: ChunkQueue) -> bool:
        """On schedule while fewer than ``inflight`` queries are unanswered (one: once the last
        is answered), or again when the last one sent is overdue (a retry)."""
        now, pending = self._now, cq.pending  # sent, not yet usable (in the server or "in the network")
        if self.hello is None or now < self._retry_at:
            return False
        if self._calls and now - self._calls[0]["sent"] > self.retry_after:  # the oldest open call stalls
            self._fail(now, "no reply (server stalled?)")
        if cq.can_pipeline:
            return True
        if now - self._last_sent > self.retry_after and pending < self.max_outstanding:
            self.log.retries += 1
            return True
        return False

    def send(self, q, obs: dict) -> None:
        req = self._request(q.tick, obs, q.prefix, q.prefix_len, q.estimate, q.horizon, q.chain)
        self.log.sent.append({"tick": q.tick, "delay": q.estimate, "prefix_len": q.prefix_len, "horizon": q.horizon,
                              "chain": q.chain, "prefix": q.prefix})
        self._calls.append(self._send(req, self._n_sent))
        self._last_sent = self._calls[-1]["sent"]
        self._n_sent += 1

    def spliced(self, t: int, record: dict) -> None:
        if self._outage is not None:
            self._outage.update(end_tick=t, end_wall=time.time(),
                                recover_s=(self._now - self._start) - self._outage["start_s"])
            self.log.faults.append(self._outage)
            self._outage = None
        self._wait = self.backoff0
        for c in [c for c in self._calls if c["tick"] <= self.cq.cur_tick]:  # older than the executing chunk
            c["future"].cancel()
            self._calls.remove(c)
