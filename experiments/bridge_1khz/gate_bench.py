"""The tick thread's Python work (a fixed ~100 µs chunk, repeated every 1 ms) while a worker thread runs
Python continuously: its duration p50/p99 with and without the TickGate, switch interval 0.1 ms.

    python experiments/bridge_1khz/gate_bench.py              # both threads free to use every core
    taskset -c 0 python experiments/bridge_1khz/gate_bench.py  # one core, as the patient runs
"""
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from tipcast.bridge.realtime import TickGate, prepare_worker


def chunk() -> np.ndarray:  # the tick's Python: small numpy ops, ~150 µs
    a = np.arange(6.0)
    for _ in range(40):
        a = np.clip(a + 0.1, 0, 5)
    return a

def worker_load(stop: threading.Event) -> int:  # the worker's Python (combined's shadow table)
    x = np.ones(6)
    while not stop.is_set():
        for _ in range(100):
            x = x * 1.0000001 + np.sin(x) * 0.0
    return 0

def run(gated: bool, n: int = 1500) -> tuple[float, float]:
    sys.setswitchinterval(1e-4)
    gate = TickGate()
    stop = threading.Event()
    pool = ThreadPoolExecutor(1, initializer=prepare_worker, initargs=(0, gate if gated else None))
    fut = pool.submit(worker_load, stop)
    time.sleep(0.05)
    ts = []
    for _ in range(n):
        time.sleep(0.0008)
        gate.close()
        t0 = time.perf_counter_ns()
        chunk()
        ts.append(time.perf_counter_ns() - t0)
        gate.open()
    stop.set()
    fut.result()
    pool.shutdown()
    ts = np.array(ts) / 1e3
    return np.percentile(ts, 50), np.percentile(ts, 99)

def main() -> None:
    alone = []
    for _ in range(300):
        t0 = time.perf_counter_ns()
        chunk()
        alone.append((time.perf_counter_ns() - t0) / 1e3)
    print(f"alone   p50 {np.percentile(alone, 50):.0f} µs p99 {np.percentile(alone, 99):.0f} µs")
    for gated in (False, True, False, True):
        p50, p99 = run(gated)
        print(f"{'gated  ' if gated else 'no gate'} p50 {p50:.0f} µs p99 {p99:.0f} µs")


if __name__ == "__main__":
    main()
