"""What a 1 kHz tick loop in Python needs from the process around it (``bridge.patient`` uses each):

- ``background_thread_priority``: the worker thread that runs the deferred ``prepare`` (a network's
  forecast, ~10 ms) gets a lower CPU priority than the tick thread (Linux: per-thread nice). On a core
  shared by both, the kernel then hands the core to the tick thread as soon as its deadline wakes it,
  instead of letting it wait for the worker's time slice (milliseconds: the skipped ticks of
  experiments/bridge_1khz). Raising one's own nice needs no privilege.
- ``TickGate``: the worker's Python waits while a tick runs. The GIL goes to a thread that asks for it
  after the switch interval (0.1 ms in the patient), so without the gate the worker's Python (combined's
  shadow table, ~4 ms per frame) takes the GIL back from the tick thread every 0.1 ms of its critical
  path. With it, the worker thread has a profile hook (``sys.setprofile``: called on every function call
  and return in that thread only) that blocks while the gate is closed: from the tick thread's wake-up
  to its publish, the worker gets the GIL at most until its next call, then gives it back and waits.
  Each wait is bounded (``GATE_MAX_WAIT_S``), so a gate left closed slows the worker (a call per wait),
  never stops it.
- ``QuietGC``: the cyclic garbage collector off during the loop (``gc.freeze`` moves everything built at
  start-up, the model included, out of its reach; ``gc.disable`` stops collections triggered by an
  allocation, which land on whichever tick allocates), and a young-generation collection run between
  ticks when there is time for it (``idle``), so cycles are still freed.
- ``spin_until``: sleeping (select) wakes up late by the timer slack and the scheduler's latency (tens to
  hundreds of µs); the last ``spin_s`` before a deadline is spent spinning on the clock instead.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import sys
import threading
import time

import numpy as np

NS = 1_000_000_000
GC_YOUNG_EVERY_NS = 50_000_000  # a young collection at most every 50 ms (JIGSAWS' frames: every ~2 frames)
GC_NEEDS_NS = 300_000  # ... and only with this much time before the next tick is due
GATE_MAX_WAIT_S = 0.05  # the longest a worker waits at a closed gate (a tick is < 1 ms)


def background_thread_priority(nice: int) -> None:
    """Lower the calling thread's CPU priority by ``nice`` (a ``ThreadPoolExecutor`` initializer); where
    the platform cannot, nothing changes (the loop still works, with more jitter)."""
    with contextlib.suppress(AttributeError, OSError):
        # under ``--realtime`` the tick thread is SCHED_FIFO and a thread it starts inherits that: at the same
        # real-time priority the worker would keep the core until it blocks, so it goes back to the normal
        # class, where its nice applies
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    if nice <= 0:
        return
    with contextlib.suppress(AttributeError, OSError):
        tid = threading.get_native_id()  # Linux: a thread's nice is its own (PRIO_PROCESS of its id)
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + nice))


class TickGate:
    """Open except while a tick runs (``close`` at wake-up, ``open`` after the publish); ``install`` in
    the worker thread makes its Python wait at a closed gate (see the module docstring).

    A worker waits at the gate wherever it is, holding whatever lock it holds (a ``Future``'s, while it
    finishes): the tick thread must take no lock the worker can hold (``Patient._prepared``, not
    ``Future.done()``), or it waits up to ``GATE_MAX_WAIT_S`` per gated call of the worker.
    """

    def __init__(self) -> None:
        self._open = threading.Event()
        self._open.set()

    def close(self) -> None:
        self._open.clear()

    def open(self) -> None:
        self._open.set()

    def install(self) -> None:
        """Run in the worker thread (a ``ThreadPoolExecutor`` initializer): its calls wait at the gate."""
        is_open, wait = self._open.is_set, self._open.wait

        def hook(frame: object, event: str, arg: object) -> None:
            if not is_open():
                wait(GATE_MAX_WAIT_S)  # releases the GIL until the tick is published

        sys.setprofile(hook)


def prepare_worker(nice: int, gate: TickGate | None) -> None:
    """The prepare worker's initializer: its lower priority and, with ``gate``, the tick gate."""
    background_thread_priority(nice)
    if gate is not None:
        gate.install()


class QuietGC:
    """``with QuietGC(): loop`` (see the module docstring); ``idle(ns_left)`` between ticks."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self.collections = 0
        self._was_enabled = gc.isenabled()
        self._last = 0

    def __enter__(self) -> QuietGC:
        if self.enabled:
            gc.collect()
            gc.freeze()
            gc.disable()
            self._last = time.monotonic_ns()
        return self

    def idle(self, ns_left: int) -> None:
        """Between ticks, ``ns_left`` before the next one is due: a young collection if one is due."""
        if not self.enabled or ns_left < GC_NEEDS_NS:
            return
        now = time.monotonic_ns()
        if now - self._last >= GC_YOUNG_EVERY_NS:
            gc.collect(0)
            self.collections += 1
            self._last = now

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            gc.unfreeze()
            if self._was_enabled:
                gc.enable()


def timing_ms(ns: np.ndarray) -> dict[str, float]:
    """p50, p99 and max of per-tick durations ``ns`` (nanoseconds), in ms (NaN for none)."""
    if len(ns) == 0:
        return {"p50_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan}
    v = ns.astype(float) / 1e6
    return {"p50_ms": float(np.percentile(v, 50)), "p99_ms": float(np.percentile(v, 99)),
            "max_ms": float(v.max())}


def spin_until(deadline_ns: int) -> None:
    """Busy-wait on the monotonic clock until ``deadline_ns`` (the caller sleeps until shortly before)."""
    while time.monotonic_ns() < deadline_ns:
        pass


__all__ = ["QuietGC", "TickGate", "background_thread_priority", "prepare_worker", "spin_until", "timing_ms"]
