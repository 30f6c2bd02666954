"""``tipcast.bridge.realtime``: what the 1 kHz loop asks of the process (worker priority, gc, spin)."""

from __future__ import annotations

import gc
import os
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from tipcast.bridge.realtime import QuietGC, background_thread_priority, spin_until


@pytest.mark.skipif(not hasattr(os, "setpriority"), reason="no per-thread nice on this platform")
def test_the_worker_thread_alone_gets_the_lower_priority() -> None:
    main = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    with ThreadPoolExecutor(1, initializer=background_thread_priority, initargs=(10,)) as pool:
        worker = pool.submit(lambda: os.getpriority(os.PRIO_PROCESS, threading.get_native_id())).result()
    assert worker == min(19, main + 10)
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == main  # the tick thread's unchanged


def test_a_real_time_tick_threads_worker_goes_back_to_the_normal_class() -> None:
    """Under ``--realtime`` the tick thread is SCHED_FIFO; the worker it starts inherits that and must leave
    it (at the same real-time priority it would hold the core until it blocks)."""
    got: dict = {}

    def tick_thread() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except (AttributeError, OSError) as exc:
            got["skip"] = str(exc)
            return
        got["tick"] = os.sched_getscheduler(0)
        with ThreadPoolExecutor(1, initializer=background_thread_priority, initargs=(10,)) as pool:
            got["worker"] = pool.submit(os.sched_getscheduler, 0).result()

    t = threading.Thread(target=tick_thread)  # a thread of its own: the test process stays as it was
    t.start()
    t.join()
    if "skip" in got:
        pytest.skip(f"SCHED_FIFO not permitted here: {got['skip']}")
    assert got["tick"] == os.SCHED_FIFO
    assert got["worker"] == os.SCHED_OTHER


def test_quiet_gc_stops_automatic_collections_and_collects_when_idle() -> None:
    assert gc.isenabled()
    with QuietGC() as quiet:
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        quiet.idle(10_000)  # too little slack: nothing
        assert quiet.collections == 0
        quiet._last -= 10**9  # a collection is due
        quiet.idle(10**6)
        assert quiet.collections == 1
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_spin_until_returns_at_the_deadline() -> None:
    t = time.monotonic_ns() + 200_000
    spin_until(t)
    assert time.monotonic_ns() >= t


def _count_calls(stop: threading.Event, counter: list[int]) -> None:
    def step() -> None:
        counter[0] += 1

    while not stop.is_set():
        step()


def test_the_tick_gate_holds_the_workers_python_while_closed_and_never_for_long() -> None:
    from tipcast.bridge.realtime import GATE_MAX_WAIT_S, TickGate, prepare_worker

    gate, stop, counter = TickGate(), threading.Event(), [0]
    with ThreadPoolExecutor(1, initializer=prepare_worker, initargs=(0, gate)) as pool:
        fut = pool.submit(_count_calls, stop, counter)
        try:
            time.sleep(0.05)
            assert counter[0] > 0  # open: the worker runs
            gate.close()
            time.sleep(0.01)  # the worker reaches its next call and waits
            before = counter[0]
            time.sleep(GATE_MAX_WAIT_S / 2)
            assert counter[0] - before <= 1  # closed: it waits (at most the call under way finishes)
            time.sleep(GATE_MAX_WAIT_S * 12)
            assert counter[0] > before  # a gate left closed slows it (a call per wait), never stops it
            gate.open()
            time.sleep(0.02)
            assert counter[0] > before + 100  # open again: full speed
        finally:
            gate.open()
            stop.set()
            fut.result(timeout=5)
    assert sys.getprofile() is None  # the hook is the worker's only
