"""The loopback harness: surgeon process -> network process -> patient (this process), UDP on 127.0.0.1 only.

(The two sender processes are in ``runtime.senders``; this module starts them and runs the patient.)

- The **surgeon** replays a trial at its rate (JIGSAWS: 30 Hz): packet t (``runtime.packet`` format)
  leaves at t0 + t · Δt, Δt = 1 / ``trial.rate_hz``.
- The **network** applies one realisation of the channel, ``tipcast.network.simulate_trace(condition,
  len(trial), seed, trial.name)``, the very trace ``transmit`` uses offline: the k-th datagram from the
  surgeon is dropped if the trace loses packet k (netem draws per packet in arrival order, so does this),
  else held for its delay and forwarded; jitter reorders packets as it would on a real path. With
  ``garbage_rate`` it also sends that many bad datagrams per second (``runtime.garbage``) to the patient.
- The **patient** is a ``tipcast.Pipeline`` (receive checks, gated estimator, bound, governor) on its own
  clock at the same rate: tick t fires at t0 + t · Δt + playout, ``Pipeline.tick`` uses packet t (if it is
  there) and returns estimate, radius and command. A tick misses its deadline if its command is ready
  later than ``budget_s`` (default: one tick) after the tick's time. Right after it comes
  ``Pipeline.prepare`` (a neural estimator's forecast for the next tick).

Authenticated by default: without a key the harness makes a fresh random one (``secrets``) that only its
own processes get; unauthenticated packets are accepted only with ``insecure=True``. Anyone on the host
can still send to the patient's port: those datagrams are counted by reason (``missing_tag``, ``bad_tag``,
...), and the kernel's drop count (``SO_RXQ_OVFL``, Linux) says how many never reached the socket.

The patient is the caller's process, so the estimator (torch or ONNX Runtime sessions included) never has
to be pickled. Every loop has a deadline; children are joined with a timeout and terminated if they
overrun; sockets have timeouts and are closed. Nothing outlives ``run_loopback``.
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import secrets
import select
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from tipcast.kinematics.schema import ticks
from tipcast.kinematics.trial import Trial
from tipcast.runtime.pipeline import Pipeline
from tipcast.runtime.receiver import Receiver
from tipcast.runtime.senders import MAX_BURST, NS, network, surgeon, tick_ns

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"
#: Transport + scheduling allowance added to the playout delay of a channel *without* a deadline (nothing is
#: late offline there): a live packet also crosses two loopback hops and two process wake-ups (p99 ~5 ms on a
#: loaded 2-core machine).
LOOPBACK_MARGIN_S = 0.010
#: With a deadline D the playout is D + this: any margin also admits packets with delay in (D, D + margin]
#: that the offline model counts late, so it is kept small (the live/offline mismatch is reported).
DEADLINE_MARGIN_S = 0.001
#: Requested receive buffer: ~12,000 datagrams, 0.1 s of a 125k/s flood. The kernel caps it at
#: net.core.rmem_max (and reports double the accepted value); the effective size is read back and reported.
RCVBUF_BYTES = 8 << 20
#: Linux's SO_RXQ_OVFL (asm-generic/socket.h; Python exposes no constant): each datagram then carries the
#: socket's cumulative drop count as ancillary data.
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
KEY_BYTES = 32


@dataclass(frozen=True)
class DemoConfig:
    """How the demo runs (the trial, estimator and channel trace are given separately)."""

    seconds: float = 20.0
    port: int = 0  # patient UDP port on 127.0.0.1 (0: any free port)
    key: bytes | None = None  # shared HMAC key (None: a fresh random key, unless ``insecure``)
    insecure: bool = False  # accept unauthenticated packets (anyone on the host can then inject positions)
    garbage_rate: float = 0.0  # bad datagrams per second sent to the patient's port by the network process
    playout_s: float | None = None  # None: the channel's deadline (or max delay) + LOOPBACK_MARGIN_S
    budget_s: float | None = None  # an estimate must be ready within this long (s) after its tick (None: by
    # the next tick, one period of the trial's rate)
    startup_timeout_s: float = 60.0
    seed: int = 0  # garbage randomness
    rcvbuf_bytes: int = RCVBUF_BYTES

    def __post_init__(self) -> None:
        if self.insecure and self.key is not None:
            raise ValueError("a key and insecure=True contradict each other: give one")
        if self.seconds <= 0:
            raise ValueError(f"seconds must be > 0, got {self.seconds}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in 0..65535, got {self.port}")

    def with_session_key(self) -> DemoConfig:
        """This config with the key the processes will share: the given one, or a fresh random one."""
        if self.insecure or self.key is not None:
            return self
        return replace(self, key=secrets.token_bytes(KEY_BYTES))


class PatientSocket:
    """The patient's UDP socket: a large receive buffer (read back) and the kernel's drop count.
    ``host``: the address to bind (the demo's 127.0.0.1; ``tipcast patient --listen`` any)."""

    def __init__(self, port: int, rcvbuf_bytes: int = RCVBUF_BYTES, host: str = LOOPBACK) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rcvbuf_requested = rcvbuf_bytes
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        # Linux doubles the value for its bookkeeping and caps it at net.core.rmem_max: report what we got.
        self.rcvbuf_effective = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            self.kernel_drops: int | None = 0
        except OSError:  # not Linux: no drop counter; reported as None ("unknown"), never as 0
            self.kernel_drops = None
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.address: tuple[str, int] = self.sock.getsockname()

    def _recv(self) -> bytes | None:
        try:
            data, ancdata, _flags, _addr = self.sock.recvmsg(65536, socket.CMSG_SPACE(4))
        except (BlockingIOError, InterruptedError):
            return None
        for level, kind, payload in ancdata:
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(payload) >= 4:
                self.kernel_drops = struct.unpack("=I", payload[:4])[0]  # cumulative since creation
        return data

    def drain(self, receiver: Receiver, latencies: list[float]) -> None:
        """Hand up to ``MAX_BURST`` queued datagrams to ``receiver``."""
        for _ in range(MAX_BURST):
            data = self._recv()
            if data is None:
                break
            if (receiver.handle_datagram(data, time.monotonic_ns()) in ("on_time", "late")
                    and not math.isnan(receiver.last_latency_s)):  # NaN: a send time not sane, not a latency
                latencies.append(receiver.last_latency_s)
        receiver.stats.kernel_drops = self.kernel_drops

    def wait_and_drain(self, until_ns: int, receiver: Receiver, latencies: list[float]) -> None:
        """Read datagrams as they come until ``until_ns``, then what was queued at that instant."""
        while (rem := until_ns - time.monotonic_ns()) > 0:
            if select.select([self.sock], [], [], rem / NS)[0]:
                self.drain(receiver, latencies)
        self.drain(receiver, latencies)

    def close(self) -> None:
        self.sock.close()


def playout_delay(deadline_s: float | None, delay_s: np.ndarray) -> float:
    """Patient playout delay: the channel's deadline, else its largest delay, plus the loopback margin."""
    if deadline_s is not None:
        return deadline_s + DEADLINE_MARGIN_S
    return float(np.max(delay_s, initial=0.0)) + LOOPBACK_MARGIN_S


def _percentiles(values_ns: np.ndarray) -> dict[str, float]:
    if len(values_ns) == 0:
        return {"p50_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan")}
    v = np.asarray(values_ns, dtype=float) / 1e6
    return {"p50_ms": float(np.percentile(v, 50)), "p99_ms": float(np.percentile(v, 99)),
            "max_ms": float(v.max())}


@dataclass
class _Children:
    procs: list[Any]
    t0_ns: Any
    go: Any
    done: Any
    ready: list[Any]
    results: Any

    def start(self, timeout: float) -> int:
        """Start the children, wait until both are ready, give them t0; return t0 (monotonic ns)."""
        for p in self.procs:
            p.start()
        deadline = time.monotonic() + timeout
        while not all(r.is_set() for r in self.ready):
            dead = [p.name for p in self.procs if not p.is_alive()]
            if dead:
                raise RuntimeError(f"demo process(es) {', '.join(dead)} died while starting "
                                   "(see their stderr)")
            if time.monotonic() > deadline:
                raise RuntimeError(f"demo processes did not start within {timeout} s")
            time.sleep(0.01)
        t0 = time.monotonic_ns() + round(0.2 * NS)  # a little slack so nobody starts late
        self.t0_ns.value = t0
        self.go.set()
        return t0

    def reports(self) -> dict[str, dict]:
        parts: dict[str, dict] = {}
        for _ in self.procs:
            try:
                role, info = self.results.get(timeout=5.0)
            except Exception:  # queue.Empty: a child died; reported by the caller, never hangs the demo
                break
            parts[role] = info
        return parts

    def stop(self) -> dict[str, int | None]:
        """Join (terminate on overrun); return each child's exit code."""
        codes: dict[str, int | None] = {}
        for p in self.procs:
            if p.pid is None:  # never started
                continue
            p.join(timeout=5.0)
            if p.is_alive():
                log.warning("terminating %s (overran its deadline)", p.name)
                p.terminate()
                p.join(timeout=2.0)
            codes[p.name] = p.exitcode
        return codes


def _make_children(ctx: Any, frames: np.ndarray, lost: np.ndarray, delay_s: np.ndarray, config: DemoConfig,
                   surgeon_sock: socket.socket, net_sock: socket.socket, dest: tuple[str, int],
                   period_ns: int) -> _Children:
    t0_ns = ctx.Value("q", 0)
    go, done = ctx.Event(), ctx.Event()
    ready_s, ready_n = ctx.Event(), ctx.Event()
    results = ctx.Queue()
    timeout = config.startup_timeout_s
    procs = [
        ctx.Process(target=surgeon, name="tipcast-surgeon", daemon=True,
                    args=(surgeon_sock, net_sock.getsockname(), frames, config.key, t0_ns, ready_s, go,
                          results, timeout, period_ns)),
        ctx.Process(target=network, name="tipcast-network", daemon=True,
                    args=(net_sock, dest, lost, delay_s, config.key, config.garbage_rate, config.seed, t0_ns,
                          ready_n, go, done, results, timeout, period_ns)),
    ]
    return _Children(procs, t0_ns, go, done, [ready_s, ready_n], results)


def _patient_loop(patient: PatientSocket, pipeline: Pipeline, n: int, t0: int, playout_ns: int,
                  period_ns: int) -> dict:
    """The tick clock: tick t at t0 + t · period + playout; per-tick estimates, timings and features."""
    receiver = pipeline.receiver
    out = {"estimates": np.empty((n, 6)), "received": np.zeros(n, dtype=bool),
           "features": np.empty((n, len(receiver.last_features))),
           "compute_ns": np.empty(n, dtype=np.int64),  # estimate latency: tick() only
           "work_ns": np.empty(n, dtype=np.int64),  # tick work: tick() + prepare()
           "lateness_ns": np.empty(n, dtype=np.int64), "latencies": [],
           # the bound and the governor (NaN / 0 without safety): radius per arm, command, state per arm
           "radius": np.full((n, 2), np.nan), "command": np.full((n, 6), np.nan),
           "state": np.zeros((n, 2), dtype=np.int8)}
    streaming = pipeline.streaming
    for t in range(n):
        due = t0 + t * period_ns + playout_ns
        patient.wait_and_drain(due, receiver, out["latencies"])
        start = time.perf_counter_ns()
        tick = pipeline.tick()  # estimate + bound + governor: the latency the robot sees
        out["compute_ns"][t] = time.perf_counter_ns() - start
        out["lateness_ns"][t] = time.monotonic_ns() - due  # when the command was ready (before prepare)
        out["estimates"][t], out["received"][t] = tick.estimate, tick.received
        out["features"][t] = receiver.last_features
        out["radius"][t], out["command"][t] = tick.radius, tick.command
        out["state"][t] = streaming.last.state  # type: ignore[union-attr]  # the codes (tick.state: names)
        # Off the critical path, inside this frame: e.g. a neural estimator's forecast for tick t+1.
        pipeline.prepare()
        out["work_ns"][t] = time.perf_counter_ns() - start
    return out


def _drain_stragglers(patient: PatientSocket, receiver: Receiver, latencies: list[float], done: Any,
                      max_delay_s: float) -> None:
    """After the last tick: count late packets and garbage until the network is done and the socket quiet."""
    deadline = time.monotonic_ns() + round((max_delay_s + 3.0) * NS)
    while time.monotonic_ns() < deadline:
        if select.select([patient.sock], [], [], 0.02)[0]:
            patient.drain(receiver, latencies)
        elif done.is_set():
            break


def run_loopback(trial: Trial, pipeline: Pipeline, lost: np.ndarray, delay_s: np.ndarray,
                 deadline_s: float | None, config: DemoConfig,
                 on_listen: Callable[[tuple[str, int], DemoConfig], None] | None = None) -> dict:
    """Run surgeon -> network -> patient for ``config.seconds`` of ``trial``; return estimates and counters.

    The patient is ``pipeline`` (a ``tipcast.Pipeline``, given the session's key here): every tick computes
    the estimate, the bound's radius and the governor's command (on the critical path: the robot needs the
    command, not the estimate); they come back as ``estimates``, ``radius``, ``command`` and ``state``.

    ``lost`` / ``delay_s`` / ``deadline_s``: the channel trace for the trial's packets (``ChannelTrace``).
    ``on_listen(address, config)`` is called once the patient's socket is bound, before anything is sent.
    """
    config = config.with_session_key()
    period_ns = tick_ns(trial.rate_hz)  # the trial's own tick: packets and the patient's clock
    budget_s = period_ns / NS if config.budget_s is None else config.budget_s
    n = min(len(trial), ticks(config.seconds, trial.rate_hz, minimum=1))
    delay_s = np.nan_to_num(np.asarray(delay_s, dtype=float)[:n], nan=0.0)  # a trace has nan where lost
    lost = np.asarray(lost, dtype=bool)[:n]
    playout_s = config.playout_s if config.playout_s is not None else playout_delay(deadline_s, delay_s)
    ctx = mp.get_context("spawn")  # no fork of a process that may hold torch / ORT threads
    patient = PatientSocket(config.port, config.rcvbuf_bytes)
    net_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    surgeon_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    children: _Children | None = None
    exit_codes: dict[str, int | None] = {}
    try:
        net_sock.bind((LOOPBACK, 0))
        surgeon_sock.bind((LOOPBACK, 0))
        if on_listen is not None:
            on_listen(patient.address, config)
        children = _make_children(ctx, np.ascontiguousarray(trial.frames[:n]), lost, delay_s, config,
                                  surgeon_sock, net_sock, patient.address, period_ns)
        t0 = children.start(config.startup_timeout_s)
        surgeon_sock.close()  # the children hold their own copies now
        net_sock.close()
        pipeline.use_key(config.key, insecure=config.insecure)
        receiver = pipeline.receiver
        live = _patient_loop(patient, pipeline, n, t0, round(playout_s * NS), period_ns)
        _drain_stragglers(patient, receiver, live["latencies"], children.done,
                          float(np.max(delay_s, initial=0.0)))
        receiver.expect_up_to(n - 1)  # the surgeon sends 0 .. n-1: trailing never-accepted ones are gaps
        parts = children.reports()
    finally:
        if children is not None:
            exit_codes = children.stop()
        for s in (net_sock, surgeon_sock):
            s.close()
        patient.close()

    lateness_ns = live["lateness_ns"]
    return {
        "n_ticks": n, "playout_ms": playout_s * 1e3, "budget_ms": budget_s * 1e3,
        "authenticated": config.key is not None,
        "estimates": live["estimates"], "received": live["received"], "features": live["features"],
        "radius": live["radius"], "command": live["command"], "state": live["state"],
        "truth": trial.psm_position[:n],
        "deadline_misses": int((lateness_ns > round(budget_s * NS)).sum()),
        "estimate_latency": _percentiles(live["compute_ns"]),
        "tick_work": _percentiles(live["work_ns"]),
        "tick_lateness": _percentiles(np.maximum(lateness_ns, 0)),
        "packet_latency": _percentiles(np.asarray(live["latencies"]) * NS),
        "receiver": receiver.stats.as_dict(),
        "socket": {"rcvbuf_requested": patient.rcvbuf_requested, "rcvbuf_effective": patient.rcvbuf_effective,
                   "kernel_drops": patient.kernel_drops},
        "surgeon": parts.get("surgeon", {"error": "no report"}),
        "network": parts.get("network", {"error": "no report"}),
        "exit_codes": exit_codes,
    }


__all__ = ["DEADLINE_MARGIN_S", "LOOPBACK", "LOOPBACK_MARGIN_S", "DemoConfig", "PatientSocket",
           "playout_delay", "run_loopback"]
