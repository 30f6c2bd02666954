"""Where a live tick's time goes: the demo's patient path, phase by phase and by function (cProfile).

Offline (no sockets, no sleeping): a c3 stream of a test trial, encoded as v1 packets, fed to the live
pipeline tick by tick. Phases, timed per tick with perf_counter_ns:
  receive   Receiver.handle_datagram (decode, HMAC, checks, replay window, buffer)
  tick      Receiver.tick: estimator step + bound step + governor step (the command)
  publish   the ROS sink's two servo_cp writes (with --ros; a DDS writer with no reader attached)
  prepare   Receiver.prepare: the estimator's and the bound's deferred work (off the critical path)
and then cProfile's top functions over the whole loop.

    python experiments/bridge_1khz/profile_tick.py [--kind damped|combined] [--ticks 3000] [--ros]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import secrets
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import pipeline_model  # noqa: E402

from tipcast.bridge.live import LivePipeline  # noqa: E402
from tipcast.bridge.sinks import TickOut  # noqa: E402
from tipcast.network import simulate_trace  # noqa: E402
from tipcast.runtime.packet import encode  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kind", default="damped", choices=["damped", "combined"])
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--ros", action="store_true")
    args = ap.parse_args()
    model, split = pipeline_model(args.kind)
    trial = max(split.test, key=len)
    n = min(args.ticks, len(trial))
    key = secrets.token_bytes(32)
    trace = simulate_trace("c3", n, 0, trial.name)
    packets = [encode(t, 0, trial.frames[t], key) for t in range(n)]
    pipe = LivePipeline(model, key)
    pipe.start(0)
    sink = None
    if args.ros:
        from tipcast.bridge.ros import RosSink

        sink = RosSink()
    phases = {k: np.zeros(n, dtype=np.int64) for k in ("receive", "tick", "publish", "prepare")}
    prof = cProfile.Profile()
    prof.enable()
    for t in range(n):
        a = time.perf_counter_ns()
        if trace.received[t]:
            pipe.handle_datagram(packets[t], 0)
        b = time.perf_counter_ns()
        st = pipe.frame_tick()
        c = time.perf_counter_ns()
        if sink is not None:
            sink.publish(TickOut(t / 30, time.time_ns(), t, True, st.received, st.estimate, st.radius,
                                 st.command, st.state))
        d = time.perf_counter_ns()
        pipe.prepare(t)
        e = time.perf_counter_ns()
        for k, v in zip(phases, (b - a, c - b, d - c, e - d), strict=True):
            phases[k][t] = v
    prof.disable()
    print(f"{args.kind}: {model.estimator.name}, {n} ticks of {trial.name} under c3 "
          f"({int(trace.received[:n].sum())} received); per tick, ms (incl. cProfile's overhead):")
    for k, v in phases.items():
        ms = v / 1e6
        print(f"  {k:8s} p50 {np.percentile(ms, 50):7.3f}  p99 {np.percentile(ms, 99):7.3f}  "
              f"max {ms.max():7.3f}  mean {ms.mean():7.3f}")
    s = io.StringIO()
    pstats.Stats(prof, stream=s).sort_stats("cumulative").print_stats(22)
    print("\n".join(line for line in s.getvalue().splitlines() if line.strip())[:6000])


if __name__ == "__main__":
    main()
