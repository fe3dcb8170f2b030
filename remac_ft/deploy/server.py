"""The policy server of ``remac-ft serve``: gRPC, one model call at a time, no pickle.

Why a server: on a real robot the policy often runs on another machine (SPEC section 10).
The server answers chunk requests with the *same* strategy objects the evaluation harness
uses (``execution.strategies``), so naive, RTC and REMAC behave as they were measured.

* Handshake: the robot sends its ``RobotSpec``; a spec with a field the proto leaves
  undefined (a NaN or non-positive period, an empty layout, ...: ``wire.spec_errors``) is
  INVALID_ARGUMENT; a robot whose action size, state layout, control period, chunk size,
  cameras or pinned fingerprint differ is refused with FAILED_PRECONDITION naming every
  mismatch. Accepted robots get a session (their own sampling-noise generator), up to
  ``max_sessions`` at once (more are refused with RESOURCE_EXHAUSTED); a session without
  traffic for ``session_idle_s`` is closed (``sessions.SessionTable``: checked on every
  call; the client's Keepalive holds a live robot's slot).
* Predict: the request is validated completely before it changes anything (``wire.decode``:
  dtype, shape, byte count, finite values; no tensor the policy does not take; 0 <= delay
  <= P - horizon; ``guard.Bounds``: no input absurdly far from the training statistics;
  the tick's bound), a bad one gets INVALID_ARGUMENT and the server goes on serving.
  Requests are served one at a time per model (a lock); a request whose session already
  sent a newer observation is answered ``superseded`` without computing -- the server
  predicts from the most recent observation it has, as often as the robot asks. A chunk
  that is not finite or is outside the training range is never sent: INTERNAL (trailing
  metadata ``x-remac-fault: chunk``), which the robot client treats as an outage; it is
  logged once per session and counted. Every reply carries the compute time and the
  prefix length and delay the policy was given.
* ``token``: checked by ``auth.RequestGate`` before any handler runs or any body is parsed:
  exactly one ``x-remac-token`` entry, equal to the token (constant time), else
  UNAUTHENTICATED.
* Messages over ``max_message_bytes`` are refused by gRPC itself (RESOURCE_EXHAUSTED).
* Log lines never carry raw client text: it is escaped and cut to 200 characters
  (``wire.printable``).

Transport is plain HTTP/2 without TLS: bind loopback (the default) or a trusted network.
"""

from __future__ import annotations

import sys
import threading
import time
from concurrent import futures
from dataclasses import dataclass

import grpc
import numpy as np
import torch

from remac_ft.deploy import policy_pb2 as pb
from remac_ft.deploy import policy_pb2_grpc as pb_grpc
from remac_ft.deploy.auth import TOKEN_KEY, RequestGate
from remac_ft.deploy.guard import DEFAULT_MAX_ACTION_Z, DEFAULT_MAX_INPUT_Z, Bounds, ValueRefused
from remac_ft.deploy.pauses import GcPauses, SlowCalls
from remac_ft.deploy.sessions import DEFAULT_IDLE_S, DEFAULT_MAX_TICK_STEP, Busy, Session, SessionTable
from remac_ft.deploy.wire import (
    DEFAULT_MAX_MESSAGE_BYTES, PROTOCOL, WireError, decode, encode, printable, spec_errors, spec_mismatches,
)
from remac_ft.execution.strategies import Strategy

__all__ = ["TOKEN_KEY", "FAULT_KEY", "LOOPBACK", "ServedPolicy", "PolicyServicer", "PolicyServer", "load_served"]

FAULT_KEY = "x-remac-fault"  # trailing metadata: "chunk" (output refused), "observation" (input out of range)
LOOPBACK = ("127.0.0.1", "localhost", "::1")


@dataclass
class ServedPolicy:
    """A strategy plus what the handshake tells the robot about it."""

    strategy: Strategy
    state_layout: str
    control_period_s: float
    fingerprint: str
    cameras: tuple = ()
    image_size: tuple = ()
    q_max: int = 0
    # guard.Bounds, in the training statistics' standard deviations (None: that bound off)
    max_input_z: float | None = DEFAULT_MAX_INPUT_Z
    max_action_z: float | None = DEFAULT_MAX_ACTION_Z

    def hello(self, session_id: str, max_bytes: int, horizon: int = 1) -> pb.HelloReply:
        pol = self.strategy.runner.policy
        p = self.strategy.chunk_size
        return pb.HelloReply(
            session_id=session_id, fingerprint=self.fingerprint, method=self.strategy.name,
            policy_type=pol.policy_type or type(pol).__name__, action_dim=pol.action_dim,
            state_dim=pol.shape_meta.state_dim, chunk_size=p, state_layout=self.state_layout,
            control_period_s=self.control_period_s, max_message_bytes=max_bytes, max_delay=p - int(horizon),
            q_max=int(self.q_max or 0), protocol=PROTOCOL)


class PolicyServicer(pb_grpc.PolicyServiceServicer):
    def __init__(self, served: ServedPolicy, *, max_sessions: int = 4, session_idle_s: float = DEFAULT_IDLE_S,
                 max_tick_step: int = DEFAULT_MAX_TICK_STEP, max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
                 log=None):
        self.served = served
        self.max_bytes = int(max_message_bytes)
        self.bounds = Bounds(served.strategy.runner.norm.stats, served.max_input_z, served.max_action_z)
        self.model_lock = threading.Lock()
        out = log or (lambda msg: print(f"[remac-ft serve] {msg}", file=sys.stderr, flush=True))
        # one line per message, whatever it quotes (client text is also cut to 200 characters where quoted)
        self.log = lambda msg: out(printable(msg, 2000, backslash=False))
        self.sessions = SessionTable(max_sessions, session_idle_s, max_tick_step, log=self.log)
        self.errors = 0
        self.requests = 0
        self.refused_chunks = 0
        # slow model calls, with their cause (gc / cpu / sched: deploy.pauses); `remove` on stop
        self.gc_pauses = GcPauses().install()
        self.slow = SlowCalls(self.log)
        # what the policy was last given, per session (the tests compare it with what was sent)
        self.received: dict[str, list[dict]] = {}
        self.record = False

    def _who(self, request_client: str, context) -> str:
        return printable(request_client) if request_client else printable(context.peer())

    # --------------------------------------------------------------------------------- RPCs
    def Handshake(self, request: pb.HelloRequest, context) -> pb.HelloReply:
        if request.protocol != PROTOCOL:
            context.abort(grpc.StatusCode.FAILED_PRECONDITION,
                          f"protocol {request.protocol} is not supported (server speaks {PROTOCOL}); "
                          "use the same remac-ft version on both sides")
        who = self._who(request.client, context)
        robot = request.robot
        bad = spec_errors(robot)
        if bad:
            self.errors += 1
            self.log(f"refused {who}: malformed spec: " + "; ".join(bad))
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, "malformed robot spec: " + "; ".join(bad))
        p = self.served.strategy.chunk_size
        horizon = int(robot.horizon) or 1
        reply = self.served.hello("", self.max_bytes, min(horizon, p))
        bad = spec_mismatches(reply, robot, self.served.cameras, self.served.image_size)
        if horizon > p:
            bad.append(f"horizon: the robot declares {horizon}, the policy's chunk has P={p}")
        if bad:
            self.log(f"refused {who}: " + "; ".join(bad))
            context.abort(grpc.StatusCode.FAILED_PRECONDITION,
                          "the robot does not match the served policy: " + "; ".join(bad))
        gen = torch.Generator(device=self.served.strategy.runner.device).manual_seed(int(request.seed))
        try:
            sid = self.sessions.open(Session(gen, client=who, min_horizon=horizon))
        except Busy as ex:
            context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED, str(ex))
        self.log(f"session {sid[:8]} opened by {who} (method {self.served.strategy.name}, seed {request.seed})")
        reply.session_id = sid
        reply.session_idle_s = self.sessions.idle_s
        reply.max_tick_step = self.sessions.max_tick_step
        return reply

    def Keepalive(self, request: pb.KeepaliveRequest, context) -> pb.KeepaliveReply:
        if self.sessions.touch(request.session_id) is None:
            context.abort(grpc.StatusCode.FAILED_PRECONDITION,
                          "unknown session (the server restarted or the session expired): handshake again")
        return pb.KeepaliveReply(session_idle_s=self.sessions.idle_s)

    def Bye(self, request: pb.ByeRequest, context) -> pb.ByeReply:
        s = self.sessions.close(request.session_id)
        if s is not None:
            refused = f" ({s.refused_chunks} refused)" if s.refused_chunks else ""
            self.log(f"session {request.session_id[:8]} closed after {s.served} chunks{refused}")
        return pb.ByeReply()

    def _parse(self, request: pb.ChunkRequest, session: Session) -> tuple[dict, np.ndarray | None, int, int]:
        strat = self.served.strategy
        pol = strat.runner.policy
        p, d_act = strat.chunk_size, pol.action_dim
        obs = {"state": decode(request.state, "state", shape=(pol.shape_meta.state_dim,))}
        if self.served.cameras:
            if not request.HasField("images"):
                raise WireError("images: missing (the policy takes camera images)")
            h, w = self.served.image_size
            obs["images"] = decode(request.images, "images", dtype="uint8",
                                   shape=(len(self.served.cameras), h, w, 3))
        elif request.HasField("images"):
            raise WireError("images: the policy takes no camera images (a state policy): send none")
        horizon = int(request.horizon)
        if not session.min_horizon <= horizon <= p:
            raise WireError(f"horizon: {horizon}, must be in [{session.min_horizon}, P={p}]"
                            + (" (the robot declared that horizon at handshake)" if session.min_horizon > 1 else ""))
        prefix = None
        if request.HasField("prefix"):
            prefix = decode(request.prefix, "prefix", shape=(p, d_act))
            if not 0 <= request.prefix_len <= p:
                raise WireError(f"prefix_len: {request.prefix_len}, must be in [0, P={p}]")
            if not 0 <= request.delay <= p - horizon:
                raise WireError(f"delay: {request.delay}, must be in [0, P - horizon = {p - horizon}]")
        elif request.delay != 0:
            raise WireError(f"delay: {request.delay} without a prefix (a query without prefix has delay 0)")
        elif request.prefix_len != 0:
            raise WireError(f"prefix_len: {request.prefix_len} without a prefix (must be 0)")
        if request.chain_tick and (prefix is None or not 0 < request.chain_tick < request.tick):
            raise WireError(f"chain_tick: {request.chain_tick}, must be 0 or in (0, tick = {request.tick}) and "
                            "come with a prefix (the tick of the robot's oldest unanswered query)")
        self.sessions.admit(session, int(request.tick))
        # last: the values are well-formed; are they sane? (the rows the strategy uses: P - horizon)
        self.bounds.check_input("state", obs["state"])
        if prefix is not None:  # (BID compares candidates with it even where the method ignores it)
            self.bounds.check_input("prefix", prefix[: p - horizon], kind="action")
        return obs, prefix, int(request.delay), horizon

    def _refuse(self, context, code, fault: str | None, message: str):
        if fault:
            context.set_trailing_metadata(((FAULT_KEY, fault),))
        context.abort(code, message)

    def Predict(self, request: pb.ChunkRequest, context) -> pb.ChunkReply:
        self.requests += 1
        session = self.sessions.get(request.session_id)
        if session is None:
            context.abort(grpc.StatusCode.FAILED_PRECONDITION,
                          "unknown session (the server restarted or the session expired): handshake again")
        try:  # every check before anything of the session changes
            obs, prefix, delay, horizon = self._parse(request, session)
        except WireError as ex:
            self.errors += 1
            value = isinstance(ex, ValueRefused)
            what = "refused an observation" if value else "bad request"
            self.log(f"{what} in session {request.session_id[:8]}: {ex}")
            self._refuse(context, grpc.StatusCode.INVALID_ARGUMENT, "observation" if value else None,
                         f"{'observation out of range' if value else 'malformed request'}: {ex}")
        self.sessions.commit(session, int(request.tick), int(request.chain_tick))
        strat = self.served.strategy
        with self.model_lock:
            if self.sessions.superseded(session, int(request.tick)):  # a newer observation is waiting
                return pb.ChunkReply(tick=request.tick, superseded=True, delay=delay,
                                     prefix_len=request.prefix_len)
            t0, cpu0, gc0 = time.perf_counter(), time.thread_time(), self.gc_pauses.total_s
            # a pipelined robot's prefix: the rows of the chunks this session was sent and the robot
            # is still waiting for replace its own (execution.chain)
            prefix = session.plan.prefix(int(request.tick), int(request.chain_tick), prefix)
            try:
                strat.generator = session.generator
                batch = {k: v[None] for k, v in obs.items()}
                chunk = strat.propose(batch, None if prefix is None else prefix[None],
                                      np.array([delay]), horizon)[0]
            except Exception as ex:  # the model failed on this input: report it, keep serving
                self.errors += 1
                self.log(f"inference failed: {ex!r}")
                self._refuse(context, grpc.StatusCode.INTERNAL, "chunk", f"inference failed: {ex!r}")
            compute = time.perf_counter() - t0
            self.slow.record(compute, time.thread_time() - cpu0, self.gc_pauses.total_s - gc0,
                             f"session {request.session_id[:8]} tick {request.tick}")
            problem = self.bounds.chunk_problem(chunk)
            if problem is not None:  # never sent to a robot
                self.refused_chunks += 1
                session.refused_chunks += 1
                if session.refused_chunks == 1:
                    self.log(f"session {request.session_id[:8]} of {session.client}: refused a chunk at tick "
                             f"{request.tick}: {problem}; further refusals of this session are counted, not logged")
                self._refuse(context, grpc.StatusCode.INTERNAL, "chunk",
                             f"chunk not sent: {problem}; hold the last action and query again")
            session.served += 1
            session.plan.record(int(request.tick), delay, chunk)
            if self.record:
                self.received.setdefault(request.session_id, []).append(
                    {"tick": int(request.tick), "delay": delay, "horizon": horizon,
                     "prefix_len": int(request.prefix_len), "state": obs["state"].copy(),
                     "prefix": None if prefix is None else prefix.copy()})
        return pb.ChunkReply(tick=request.tick, chunk=encode(chunk), compute_s=compute, delay=delay,
                             prefix_len=request.prefix_len)


class PolicyServer:
    """A started gRPC server around a ``ServedPolicy``; ``port=0`` picks a free port.

    ``workers`` (default 4 per session + 4): every session may have a few queries waiting
    on the model lock (the client re-sends an overdue one) and a keepalive; the pool must
    not be so small that a live robot's keepalive waits behind them past ``session_idle_s``."""

    def __init__(self, served: ServedPolicy, host: str = "127.0.0.1", port: int = 50051, *,
                 token: str | None = None, max_sessions: int = 4, workers: int | None = None,
                 max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES, session_idle_s: float = DEFAULT_IDLE_S,
                 max_tick_step: int = DEFAULT_MAX_TICK_STEP, log=None):
        self.servicer = PolicyServicer(served, max_sessions=max_sessions, session_idle_s=session_idle_s,
                                       max_tick_step=max_tick_step, max_message_bytes=max_message_bytes, log=log)
        self.gate = RequestGate(token, log=self.servicer.log)
        opts = [("grpc.max_receive_message_length", int(max_message_bytes)),
                ("grpc.max_send_message_length", int(max_message_bytes)),
                ("grpc.so_reuseport", 0)]
        workers = int(workers) if workers else 4 * int(max_sessions) + 4
        self.server = grpc.server(futures.ThreadPoolExecutor(max_workers=workers), options=opts,
                                  interceptors=[self.gate])
        pb_grpc.add_PolicyServiceServicer_to_server(self.servicer, self.server)
        self.host = host
        self.port = self.server.add_insecure_port(f"{_bracket(host)}:{int(port)}")
        if self.port == 0:
            raise OSError(f"could not bind {host}:{port} (in use? pick another port=)")
        self.server.start()

    @property
    def address(self) -> str:
        return f"{_bracket(self.host)}:{self.port}"

    def stop(self, grace: float | None = 1.0) -> None:
        self.server.stop(grace).wait()
        self.servicer.gc_pauses.remove()

    def wait(self) -> None:
        self.server.wait_for_termination()


def _bracket(host: str) -> str:
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def load_served(ckpt: str, method: str = "remac", *, device: str = "cpu", num_steps: int | None = None,
                rtc_beta: float | None = None, max_input_z: float | None = DEFAULT_MAX_INPUT_Z,
                max_action_z: float | None = DEFAULT_MAX_ACTION_Z, vlash_from: int | None = None,
                min_delay: int | None = None) -> ServedPolicy:
    """Load ``ckpt`` (anything ``remac_ft.runs.load_run`` accepts) and build ``method``'s strategy
    with the run's sampling settings, as ``remac-ft eval`` does; ``max_input_z`` /
    ``max_action_z`` are the value bounds of ``guard.Bounds``."""
    from remac_ft.checkpoint import policy_fingerprint
    from remac_ft.deploy.wire import served_layout
    from remac_ft.execution.strategies import make_strategy
    from remac_ft.policies.runner import PolicyRunner
    from remac_ft.runs import load_run

    run = load_run(ckpt)
    base = PolicyRunner(*run.base, device=device) if run.base is not None else None
    remac = PolicyRunner(*run.remac, device=device) if run.remac is not None else None
    tt = getattr(run, "ttrtc", None)  # a training-time RTC finetune, where the run has one
    ttrtc = PolicyRunner(*tt, device=device) if tt is not None else None
    recipe = run.recipe or {}
    sampling = dict(recipe.get("sampling") or {})
    sampling.update({k: v for k, v in (run.sampling or {}).items() if v is not None})
    kw = {"num_steps": num_steps if num_steps is not None else sampling.get("num_steps"),
          "init": sampling.get("init", "prefix"),
          "rtc_beta": float(rtc_beta if rtc_beta is not None else (recipe.get("eval") or {}).get("rtc_beta", 5.0))}
    vl = getattr(run, "vlash", None)  # a VLASH finetune (queried from the committed state: server side)
    vlash = PolicyRunner(*vl, device=device) if vl is not None else None
    # vlash_from (the delay below which VLASH's queries go to the base): given, else the run's eval.vlash_from
    kw["vlash_from"] = int(vlash_from if vlash_from is not None else (recipe.get("eval") or {}).get("vlash_from", 0) or 0)
    # min_delay (the smallest delay a query is told): given, else the run's eval.min_delay
    kw["min_delay"] = int(min_delay if min_delay is not None else (recipe.get("eval") or {}).get("min_delay", 0) or 0)
    strategy = make_strategy(method, base, remac, ttrtc=ttrtc, vlash=vlash, **kw)
    if strategy.schedule != "async" or strategy.ensemble:
        raise ValueError(f"method {method!r} cannot be served: the robot client executes the latest chunk "
                         "asynchronously (serve naive, rtc, remac, remac+rtc, bid, ...)")
    sm = strategy.runner.policy.shape_meta
    layout, period = served_layout(run)  # task.name=dataset: the dataset's features and fps
    return ServedPolicy(strategy, layout, period,
                        policy_fingerprint(strategy.runner.policy),
                        tuple(sm.cameras), tuple(sm.image_size) if sm.cameras else (),
                        {id(remac): run.q_max, id(ttrtc): getattr(run, "ttrtc_q_max", None),
                         id(vlash): getattr(run, "vlash_q_max", None)}.get(
                            id(strategy.runner)) or 0, max_input_z=max_input_z, max_action_z=max_action_z)
