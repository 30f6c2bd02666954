"""Where a live tick's critical path spends its time, per component (issue 11's and 12's ≤ 0.5 ms).

``tipcast bench-latency`` times the whole critical path (datagram in → estimate, radius and command out).
This script times its pieces inside the same loop (``tipcast.runtime.latency.time_ticks``'s: datagram,
``Receiver.tick``, then ``Receiver.prepare`` off the clock), by wrapping each component's method with a
``perf_counter_ns`` pair: the receiver's datagram handling, the plausibility gate (admit, clamp), the
estimator's step and its candidates', the bound's step and the governor. Nested wrappers overlap (the
estimator's ``step`` includes its gate's and its candidates'), so the rows do not add up to the total.
The wrappers cost ≈ 0.3 µs each: compare the rows with each other and across code versions on the same
box, not with ``bench-latency``'s totals.

Printed per component: calls, p50 / p99 per call (µs) and the mean cost per tick (µs, over all ticks).

    PYTHONPATH=src python benchmarks/latency_breakdown.py --data ../shared/data/jigsaws \
        --checkpoint runs/kt_s0 --estimator combined --backend onnx
"""

from __future__ import annotations

import argparse
import functools
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

from tipcast.cli.options import load_split
from tipcast.estimators import base as estimator_base
from tipcast.estimators import combined as combined_module
from tipcast.estimators import extrapolation, gate, make_estimator, neural
from tipcast.protocol.streams import fit_streams
from tipcast.runtime import receiver as receiver_module
from tipcast.runtime import streaming
from tipcast.runtime.export import load_neural_estimator, with_backend
from tipcast.runtime.latency import _streams
from tipcast.runtime.packet import encode
from tipcast.runtime.session import calibrate_live
from tipcast.safety import bounds, governor

#: (class, method, label) of every timed component
COMPONENTS = (
    (receiver_module.Receiver, "handle_datagram", "receiver: datagram"),
    (estimator_base.Estimator, "step", "estimator step (nested)"),
    (gate.GateState, "admit", "gate: admit"),
    (gate.GateState, "clamp", "gate: clamp"),
    (neural.NeuralEstimator, "_step", "neural _step"),
    (extrapolation.DampedVelocity, "_step", "damped velocity _step"),
    (combined_module.CombinedEstimator, "_score_pending", "combined: deferred work"),
    (streaming.LiveSafety, "step", "safety: step"),
    (bounds.ConformalBound, "step", "bound: step"),
    (governor.Governor, "step", "governor: step"),
)


def instrument(timing: dict[str, list[int]], on: list[bool]) -> None:
    """Wrap every component's method with a clock, active while ``on[0]``."""
    for cls, name, label in COMPONENTS:
        if name not in cls.__dict__:  # inherited: the base's wrapper times it already
            continue
        method = getattr(cls, name)

        def timed(*a, _m=method, _label=label, **k):
            if not on[0]:
                return _m(*a, **k)
            start = time.perf_counter_ns()
            out = _m(*a, **k)
            timing[_label].append(time.perf_counter_ns() - start)
            return out

        setattr(cls, name, functools.wraps(method)(timed))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None, help="JIGSAWS root; default: synthetic")
    ap.add_argument("--checkpoint", type=Path, default=None, help="run dir (for informer / combined)")
    ap.add_argument("--estimator", default="combined", help="damped-velocity, informer or combined")
    ap.add_argument("--backend", default="onnx", help="eager, torchscript or onnx (neural ones)")
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--condition", default="c3")
    args = ap.parse_args()
    torch.set_num_threads(1)
    split = load_split(args.data, "Knot_Tying")
    train = fit_streams(split.train)
    ref = make_estimator("damped-velocity").fit(train)
    bound, limits, _ = calibrate_live(ref, split)  # as bench-latency: one calibration for every estimator
    if args.estimator == "damped-velocity":
        est = ref
    else:
        if args.checkpoint is None:
            raise SystemExit("--checkpoint is needed for a neural estimator")
        est = load_neural_estimator(args.checkpoint, threads=1).fit(train)
        if args.estimator == "combined":
            est = make_estimator("combined", neural=est).fit(train, weight_streams=fit_streams(split.val))
        est = with_backend(est, args.backend, 1)
    timing: dict[str, list[int]] = defaultdict(list)
    on = [False]
    instrument(timing, on)
    total: list[int] = []
    warmup, n = 200, 0
    for stream in _streams(split.test, args.condition):
        frames, received = stream.trial.frames, stream.received
        datagrams = [encode(t, 0, frames[t], None) if received[t] else None for t in range(len(stream))]
        rx = receiver_module.Receiver(streaming.StreamingEstimator(est, safety=streaming.LiveSafety(
            bound, limits)), key=None, insecure=True)  # this process's own datagrams: no socket
        for data in datagrams:
            on[0] = n >= warmup
            start = time.perf_counter_ns()
            if data is not None:
                rx.handle_datagram(data, 0)
            rx.tick()
            if on[0]:
                total.append(time.perf_counter_ns() - start)
            on[0] = False
            rx.prepare()
            n += 1
            if n == warmup + args.ticks:
                break
        if n == warmup + args.ticks:
            break
    print(f"{args.estimator} [{args.backend}], {args.ticks} ticks of {args.condition}")
    print("| component | calls | p50 µs | p99 µs | µs per tick |\n|---|---|---|---|---|")
    for label, ns in [("critical path (total)", total), *sorted(timing.items())]:
        us = np.asarray(ns, float) / 1e3
        print(f"| {label} | {len(us)} | {np.percentile(us, 50):.1f} | {np.percentile(us, 99):.1f} | "
              f"{us.sum() / len(total):.1f} |")


if __name__ == "__main__":
    main()
