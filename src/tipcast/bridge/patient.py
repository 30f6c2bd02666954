"""``tipcast patient``'s loop: authenticated UDP in, one command per tick out to a sink, on a monotonic clock.

Timeline. Nothing is commanded before the first authentic packet (seq s, arriving at a). Frame k is then
due at ``a + (k − s)/rate_frames + playout``; the patient's own clock ticks every 1/``rate_hz`` from frame s's
due time. Each tick (the critical path, timed): read the socket, run the pipeline for every frame due by the
tick's time (normally at most one; more only to catch up), publish the tick's command. Then, off it: the
snapshot, the sink's flush, the watchdog, and the deferred work (``prepare``: a neural forecast takes
milliseconds) in a worker thread, so the ticks between two frames keep their deadlines. Datagrams read
meanwhile are held and handed over, in arrival order, once it is done (between ticks; at the latest before
the next frame tick): the pipeline sees what it sees with ``prepare`` inline (``background_prepare=False``).

A tick misses its deadline when its command is published more than ``budget_s`` (default one tick period)
after its due time; a tick the loop could not even start before the next one was due is skipped and counted.

Watchdog: no valid packet for ``watchdog_s`` → the governor holds (``LivePipeline.hold``) until one comes.
``operator`` (e.g. the ROS sink's ``console/operator_present``, read between ticks): while it says the
operator is away, every tick holds; when they are back, the command rejoins. A surgeon that comes back far
ahead (its packets ``too_early`` for the ring) is rejoined at its sequence number, the governor at rest.
``measured`` (the ROS sink's ``PSMn/measured_cp``): each sample is recorded (``Recorder.measured``) and its
distance to the last command of that arm reported; a message that is not a usable pose is a counted drop.
Stops ``seconds`` after it starts listening (waiting for the surgeon included) or on ``stop()`` (the CLI's
SIGINT/SIGTERM handler), and returns the summary.
"""

from __future__ import annotations

import math
import select
import sys
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from tipcast.bridge.live import CommandSnapshot, LivePipeline
from tipcast.bridge.poses import unpack_pose
from tipcast.bridge.realtime import QuietGC, TickGate, prepare_worker, spin_until, timing_ms
from tipcast.bridge.sinks import NullSink, Sink, TickOut
from tipcast.kinematics.schema import FRAME_RATE_HZ
from tipcast.runtime.loopback import RCVBUF_BYTES, PatientSocket
from tipcast.runtime.streaming import SafeTick
from tipcast.safety import STATES, count_violations

NS = 1_000_000_000
MAX_BURST = 256  # datagrams read per wake-up at most, so a flood cannot hold a tick back


@dataclass(frozen=True)
class PatientConfig:
    host: str = "127.0.0.1"
    port: int = 0
    rate_hz: float | None = None  # None: the packets' frame rate
    frame_rate_hz: float = FRAME_RATE_HZ  # the v1 packets' rate: one frame of the recording per packet
    seconds: float | None = None  # run time from listening (waiting included); None: until stopped
    playout_s: float = 0.02  # how long after a frame's expected arrival its tick waits for it
    budget_s: float | None = None  # None: one tick period
    watchdog_s: float = 0.5
    first_packet_timeout_s: float | None = None  # None: wait as long as ``seconds`` allows (or forever)
    background_prepare: bool = True  # the deferred work in a worker thread (see the module docstring)
    rcvbuf_bytes: int = RCVBUF_BYTES
    # 1 kHz (bridge.realtime): spin the last spin_s before each deadline (off by default: on a shared core
    # the spinning costs the process its scheduling priority), the prepare worker at this much lower
    # priority (nice), no automatic garbage collection during the loop (collected between ticks)
    spin_s: float = 0.0
    worker_nice: int = 10
    tick_gate: bool = True  # the worker's Python waits while a tick runs (bridge.realtime.TickGate)
    quiet_gc: bool = True

    def __post_init__(self) -> None:
        for name in ("rate_hz", "seconds", "budget_s"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"patient: {name} must be > 0, got {v}")
        if not self.watchdog_s > 0 or not self.playout_s >= 0:
            raise ValueError("patient: watchdog_s must be > 0 and playout_s >= 0")

    @property
    def tick_rate(self) -> float:
        return self.rate_hz if self.rate_hz is not None else self.frame_rate_hz


class Recorder(Protocol):
    def received(self, t_ns: int, data: bytes) -> None: ...

    def tick(self, out: TickOut, frame_tick: bool) -> None: ...

    def frame(self, tick: SafeTick) -> None: ...

    def measured(self, t_ns: int, arm: int, data: bytes) -> None: ...


class Patient:
    """The loop above; ``run()`` returns the summary (``summary`` keys are the CLI's --json)."""

    def __init__(self, config: PatientConfig, pipeline: LivePipeline, sink: Sink | None = None,
                 snapshot: CommandSnapshot | None = None, recorder: Recorder | None = None,
                 on_listen: Callable[[tuple[str, int]], None] | None = None,
                 operator: Callable[[], bool | None] | None = None,
                 measured: Callable[[], list[tuple[int, bytes]]] | None = None) -> None:
        self.cfg, self.pipe, self.sink = config, pipeline, sink or NullSink()
        self.snapshot, self.recorder, self.on_listen = snapshot, recorder, on_listen
        self.operator = operator  # the operator's presence (None: unknown); away -> hold
        self.operator_away_events = 0
        self.measured = measured  # (arm, XCDR1 bytes) of the robot's own poses since the last call
        self._measured_mm: tuple[list[float], list[float]] = ([], [])  # per arm: |command - measured|
        self.measured_dropped = 0
        self._stop = False
        self.period_ns = round(NS / config.tick_rate)
        self.frame_ns = NS / config.frame_rate_hz
        self.budget_ns = round((config.budget_s or 1.0 / config.tick_rate) * NS)
        self.spin_ns = round(config.spin_s * NS)
        self._gc = QuietGC(False)
        self._gate = TickGate()
        self.outcomes: Counter[str] = Counter()
        self.last_valid_ns = 0
        self.anchor: tuple[int, int] | None = None  # (seq, due time of that frame's tick, ns)
        self.watchdog_trips = 0
        self.rejoins = 0
        self.restored_command = False
        self.created_ns = time.monotonic_ns()  # the pipeline is ready (model loaded) before this
        self.listen_ns = self.created_ns
        self.end_ns: int | None = None
        self.first_packet_ns: int | None = None
        self.first_command_ns: int | None = None
        # per tick (appended: a run's length is not known in advance)
        self._lat: list[int] = []
        self._work: list[int] = []
        self._publish: list[int] = []  # the sink's own share of each tick's work (a DDS write can block)
        self._busy: list[bool] = []  # was the worker's prepare running when the tick started? (profiling)
        self._missed_skipped = 0
        self._frame_cmds: list[np.ndarray] = []
        self._frame_state: list[np.ndarray] = []
        self._frame_received: list[bool] = []
        self._frame_radius: list[np.ndarray] = []
        self._frame_estimate: list[np.ndarray] = []
        self._frame_seq: list[int] = []
        self._pool: ThreadPoolExecutor | None = None
        self._pending: Future | None = None  # the worker's prepare, while it runs
        # set by the worker when its prepare is over: read where the gate is closed, unlike Future.done(),
        # which takes the future's lock, held by the worker while it finishes, gated (50 ms per call: the
        # 50-500 ms stalls of experiments/bridge_1khz)
        self._prepared = True
        self._held: list[tuple[bytes, int]] = []  # datagrams read while it runs
        # A restarted patient refuses every sequence number up to the last one its predecessor commanded
        # (the snapshot's): the replay window lives in memory, so without this an old recorded packet
        # replayed to a fresh patient would be accepted as its first.
        self.seq_floor = -1
        last = snapshot.read() if snapshot is not None else None
        if last is not None:
            self.seq_floor = last[0]
            window = pipeline.receiver.window
            for seq in range(max(0, last[0] - window.size + 1), last[0] + 1):
                window.accept(seq)

    def stop(self) -> None:
        self._stop = True

    # -- receiving ---------------------------------------------------------------------------------------
    def _frame_due(self, seq: int) -> int:
        s0, t0 = self.anchor  # type: ignore[misc]
        return t0 + round((seq - s0) * self.frame_ns)

    def _start(self, seq: int, arrival_ns: int) -> None:
        restored = self.snapshot.read(self.pipe.limits) if self.snapshot is not None else None
        if restored is None and self.pipe.last is not None:  # a rejoin within this run
            restored = (self.pipe.last_seq, self.pipe.last.command)
        self.pipe.start(seq, None if restored is None else restored[1])
        self.restored_command = self.restored_command or restored is not None
        self.anchor = (seq, arrival_ns + round(self.cfg.playout_s * NS))
        if self.first_packet_ns is None:
            self.first_packet_ns = arrival_ns

    def _handle(self, sock: PatientSocket, data: bytes, now: int) -> None:
        if self.recorder is not None:
            self.recorder.received(now, data)
        if self._pending is not None:  # the pipeline is busy in the worker: later, in arrival order
            self._held.append((data, now))
            return
        self._use(data, now)

    def _settle(self) -> None:
        """Wait for the worker's prepare, then hand the pipeline what arrived meanwhile."""
        if self._pending is None:
            return
        self._gate.open()  # the worker must not wait for the tick that waits for it
        self._pending.result()  # re-raises the worker's exception, if any
        self._pending = None
        held, self._held = self._held, []
        for data, arrival in held:
            self._use(data, arrival)

    def _use(self, data: bytes, now: int) -> None:
        pipe = self.pipe
        if not pipe.started or (pipe.hold and len(data) and self._far_ahead(data)):
            seq = pipe.peek_seq(data)
            if seq is None or seq <= self.seq_floor:  # not authentic, or not newer than the last run's
                self.outcomes[pipe.handle_datagram(data, now)] += 1  # counted by the receiver's checks
                return
            if pipe.started:
                self.rejoins += 1
            self._start(seq, now)
        outcome = pipe.handle_datagram(data, now)
        self.outcomes[outcome] += 1
        if outcome in ("on_time", "late"):
            self.last_valid_ns = now
            if pipe.hold:
                pipe.hold = False

    def _far_ahead(self, data: bytes) -> bool:
        seq = self.pipe.peek_seq(data)
        return seq is not None and seq >= self.pipe.next_frame + self.pipe.streaming.capacity

    def _drain(self, sock: PatientSocket) -> None:
        for _ in range(MAX_BURST):
            data = sock._recv()  # the demo's socket layer (kernel drop counter included)
            if data is None:
                break
            self._handle(sock, data, time.monotonic_ns())
        self.pipe.receiver.stats.kernel_drops = sock.kernel_drops

    def _wait(self, sock: PatientSocket, until_ns: int) -> None:
        wake = until_ns - self.spin_ns  # sleep until shortly before the deadline, then spin (bridge.realtime)
        while (rem := wake - time.monotonic_ns()) > 0 and not self._stop:
            if self._pending is not None and self._prepared:  # the held datagrams now, not in a tick
                self._settle()
            if select.select([sock.sock], [], [], min(rem / NS, 0.1))[0]:
                self._drain(sock)
        self._gate.close()  # from here to the publish, the worker's Python waits (bridge.realtime)
        self._drain(sock)
        spin_until(until_ns)

    # -- ticking -----------------------------------------------------------------------------------------
    def _tick(self, due: int, t_s: float) -> bool:
        """One tick's critical path; returns whether it ran a frame."""
        pipe = self.pipe
        ran = None
        self._ran_now = []
        if self._pending is not None and self._frame_due(pipe.next_frame) <= due:
            self._settle()
        while self._frame_due(pipe.next_frame) <= due:
            seq = pipe.next_frame
            tick = pipe.frame_tick()
            pipe.last_seq = seq
            ran = seq
            self._keep_frame(seq, tick)
            self._ran_now.append(tick)
        last = pipe.last
        if last is None:
            return False
        fraction = (due - self._frame_due(pipe.last_seq)) / self.frame_ns
        command = last.command if ran is not None else pipe.command_at(fraction)
        out = TickOut(t_s=t_s, stamp_ns=time.time_ns(), seq=pipe.last_seq, frame_tick=ran is not None,
                      received=last.received if ran is not None else False, estimate=last.estimate,
                      radius=last.radius, command=command, state=last.state, rotation=pipe.rotation)
        p0 = time.perf_counter_ns()
        self.sink.publish(out)
        self._publish.append(time.perf_counter_ns() - p0)
        self._out = out
        return ran is not None

    def _prepare(self, seq: int) -> None:
        try:
            self.pipe.prepare(seq)
        finally:
            self._prepared = True

    def _keep_frame(self, seq: int, tick: SafeTick) -> None:
        self._frame_seq.append(seq)
        self._frame_cmds.append(tick.command)
        self._frame_state.append(tick.state)
        self._frame_received.append(tick.received)
        self._frame_radius.append(tick.radius)
        self._frame_estimate.append(tick.estimate)

    def _after(self, ran: bool, now: int) -> None:
        """Off the critical path: deferred work, snapshot, flush, watchdog."""
        pipe, out = self.pipe, self._out
        if ran:
            if self._pool is not None:
                self._prepared = False
                self._pending = self._pool.submit(self._prepare, pipe.last_seq)
            else:
                pipe.prepare(pipe.last_seq)
        if self.snapshot is not None:
            self.snapshot.write(out.seq, out.command)
        if self.recorder is not None:
            for extra in self._ran_now[:-1]:  # frames a late tick caught up on: recorded, never sent
                self.recorder.frame(extra)
            self.recorder.tick(out, ran)
        self.sink.flush()
        if self.operator is not None:  # e.g. RosSink.poll_operator: None until heard
            present = self.operator()
            away = present is False
            if away and not pipe.safety.away:
                self.operator_away_events += 1
            pipe.safety.away = away
        if self.measured is not None:
            self._compare_measured(out.command, now)
        if not pipe.hold and now - self.last_valid_ns > self.cfg.watchdog_s * NS:
            pipe.hold = True
            self.watchdog_trips += 1

    def _compare_measured(self, command: np.ndarray, now: int) -> None:
        for arm, data in self.measured():  # type: ignore[misc]
            if self.recorder is not None:
                self.recorder.measured(now, arm, data)
            pose = unpack_pose(data)
            if pose is None or arm not in (0, 1):
                self.measured_dropped += 1
                continue
            d = math.dist(pose[1], command[3 * arm:3 * arm + 3].tolist())
            self._measured_mm[arm].append(d * 1e3)

    def run(self) -> dict:
        cfg = self.cfg
        sock = PatientSocket(cfg.port, cfg.rcvbuf_bytes, host=cfg.host)
        # --seconds counts from here: waiting for the surgeon is part of the run
        self.listen_ns = time.monotonic_ns()
        self.end_ns = None if cfg.seconds is None else self.listen_ns + round(cfg.seconds * NS)
        switch = sys.getswitchinterval()
        if cfg.background_prepare:
            gate = self._gate if cfg.tick_gate else None
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="tipcast-prepare",
                                            initializer=prepare_worker, initargs=(cfg.worker_nice, gate))
            # the worker's Python (a combined estimator's weighting) holds the GIL: let the tick take it
            # back within 0.1 ms instead of the default 5 ms
            sys.setswitchinterval(1e-4)
        try:
            if self.on_listen is not None:
                self.on_listen(sock.address)
            with QuietGC(cfg.quiet_gc) as self._gc:
                self._loop(sock)
            self._settle()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
                sys.setswitchinterval(switch)
            sock.close()
            self.sink.close()
        return self.summary(sock)

    def _wait_first(self, sock: PatientSocket) -> bool:
        limit = self.cfg.first_packet_timeout_s
        deadline = None if limit is None else time.monotonic_ns() + round(limit * NS)
        while self.anchor is None and not self._stop:
            now = time.monotonic_ns()
            if (deadline is not None and now > deadline) or (self.end_ns is not None and now > self.end_ns):
                return False
            if select.select([sock.sock], [], [], 0.1)[0]:
                self._drain(sock)
        return self.anchor is not None

    def _loop(self, sock: PatientSocket) -> None:
        if not self._wait_first(sock):
            return
        t0 = self._frame_due(self.anchor[0])  # type: ignore[index]
        end = self.end_ns
        j, rate = 0, self.cfg.tick_rate
        while not self._stop:
            due = t0 + round(j * NS / rate)  # not j * period: at the frame rate a tick is exactly a frame
            if end is not None and due >= end:
                break
            self._wait(sock, due)
            start = time.perf_counter_ns()
            busy = not self._prepared
            try:
                ran = self._tick(due, (due - t0) / NS)
            finally:
                self._gate.open()
            done = time.monotonic_ns()
            if self.pipe.last is not None:
                if self.first_command_ns is None:
                    self.first_command_ns = done
                self._lat.append(done - due)
                self._work.append(time.perf_counter_ns() - start)
                self._busy.append(busy)
                self._after(ran, done)
            j += 1
            newest = int((time.monotonic_ns() - t0) * rate / NS)  # the newest tick already due
            if newest > j:  # ticks j .. newest-1 cannot run on time any more: skipped, counted as misses
                self._missed_skipped += newest - j
                j = newest
            self._gc.idle(t0 + round(j * NS / rate) - time.monotonic_ns())  # off the critical path

    # -- the report --------------------------------------------------------------------------------------
    def summary(self, sock: PatientSocket) -> dict:
        lat, work = np.asarray(self._lat, dtype=np.int64), np.asarray(self._work, dtype=np.int64)
        busy = np.asarray(self._busy, dtype=bool)
        ticks = len(lat) + self._missed_skipped
        misses = int((lat > self.budget_ns).sum()) + self._missed_skipped
        state = np.asarray(self._frame_state).reshape(-1, 2)
        n_frames = len(state)
        received = np.asarray(self._frame_received, dtype=bool)
        cmd = np.asarray(self._frame_cmds).reshape(-1, 6)
        rx = self.pipe.receiver.stats.as_dict()
        first_ms = (None if self.first_command_ns is None or self.first_packet_ns is None
                    else (self.first_command_ns - self.first_packet_ns) / 1e6)
        return {
            "listen": f"{sock.address[0]}:{sock.address[1]}", "rate_hz": self.cfg.tick_rate,
            "frame_rate_hz": self.cfg.frame_rate_hz, "playout_ms": self.cfg.playout_s * 1e3,
            "budget_ms": self.budget_ns / 1e6, "estimator": self.pipe.pipeline.estimator.name,
            "ticks": ticks, "deadline_misses": misses, "miss_fraction": misses / ticks if ticks else 0.0,
            "skipped_ticks": self._missed_skipped, "gc_collections": self._gc.collections,
            "tick_latency_ms": timing_ms(lat),  # tick's due time -> its command published
            "tick_work_ms": timing_ms(work),  # the critical path's own time (receive excluded)
            "tick_publish_ms": timing_ms(np.asarray(self._publish, dtype=np.int64)),  # of which the sink's
            # where the misses come from: the ticks that started while the worker's prepare ran
            "ticks_while_preparing": int(busy.sum()),
            "misses_while_preparing": int((lat[busy] > self.budget_ns).sum()),
            "frames": n_frames, "frames_received": int(received.sum()),
            "state_fraction": {name: float((state == code).mean()) if n_frames else 0.0
                               for code, name in enumerate(STATES)},
            "limit_violations": count_violations(cmd, self.pipe.limits) if n_frames else 0,
            "watchdog_trips": self.watchdog_trips, "rejoins": self.rejoins,
            "operator_away_events": self.operator_away_events,
            "started_from_snapshot": self.restored_command,
            "ms_first_packet_to_first_command": first_ms,
            "datagrams": rx["datagrams"], "rejected": rx["rejected"], "rejected_by_reason":
                rx["rejected_by_reason"], "late": rx["late"], "on_time": rx["on_time"],
            "kernel_drops": rx["kernel_drops"], "outcomes": dict(self.outcomes),
            "sink_write_failures": getattr(self.sink, "write_failures", 0),
            **({} if self.measured is None else {"measured": self._measured_summary()}),
        }

    def _measured_summary(self) -> dict:
        """The robot's own poses against the commands: samples per arm, drops, distance percentiles (mm)."""
        out: dict = {"dropped": self.measured_dropped}
        for name, d in zip(("left", "right"), self._measured_mm, strict=True):
            v = np.asarray(d, dtype=float)
            out[name] = {"samples": len(v), **({"p50_mm": float(np.percentile(v, 50)),
                                                "p99_mm": float(np.percentile(v, 99)),
                                                "max_mm": float(v.max())} if len(v) else {})}
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        """Per frame tick: seq, estimate, radius, command, state, received (for tests and offline scoring)."""
        return {"seq": np.asarray(self._frame_seq, dtype=np.int64),
                "estimate": np.asarray(self._frame_estimate).reshape(-1, 6),
                "radius": np.asarray(self._frame_radius).reshape(-1, 2),
                "command": np.asarray(self._frame_cmds).reshape(-1, 6),
                "state": np.asarray(self._frame_state).reshape(-1, 2),
                "received": np.asarray(self._frame_received, dtype=bool)}


__all__ = ["Patient", "PatientConfig", "Recorder"]
