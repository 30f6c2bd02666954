"""Per-tick latency of the live receive path, per estimator and backend, batch 1, one thread by default.

Two numbers per tick, both timed with ``time.perf_counter_ns``:

- **estimate latency** (``estimate_latency``): from the tick until its estimate is ready: parse the tick's
  datagram if it arrived (``Receiver.handle_datagram``: decode, checks, buffer) and ``Receiver.tick``
  (``estimator.step``). This is what the robot waits for, the critical path.
- **estimate CPU time** (``estimate_cpu``): the same span on the thread's CPU clock
  (``time.thread_time_ns``): what the code costs, without the scheduler's preemptions, which dominate the
  wall-clock p99 on a shared, loaded machine.
- **tick work** (``tick_work``): the estimate plus ``Receiver.prepare`` (``estimator.prepare``), run right
  after the estimate is emitted: all the compute one tick costs, which must fit far inside the 33 ms frame.
  For a neural estimator the forward pass lives here (one per received tick, ready before the next tick),
  so a lost tick's estimate is a table lookup and a received tick's is its packet.

With ``safety`` (a ``LiveSafety``) the estimate latency is the *safe output*'s: estimate + the bound's
radius (online update on) + the governor's command, what the robot needs each tick. ``bench`` times every
estimator both ways (``path``: ``estimate`` / ``safe``), each on a fresh copy of the same calibration.

The stream is a trial sent through a loss condition (c3 by default), looped over trials and trace seeds
until ``ticks`` ticks; the first ``warmup`` ticks are not counted. Percentiles are reported over all ticks
and apart for received and lost ticks (``all`` / ``received`` / ``lost``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import torch

from tipcast.estimators.base import Estimator
from tipcast.estimators.neural import NeuralEstimator, TrainedNetwork
from tipcast.kinematics.trial import Trial
from tipcast.network import transmit
from tipcast.network.stream import ReceivedStream
from tipcast.neural.features import FeatureConfig, compute_stats
from tipcast.neural.models import build_model
from tipcast.neural.prior import DampedPrior
from tipcast.runtime.packet import encode
from tipcast.runtime.pipeline import Pipeline
from tipcast.runtime.receiver import Receiver
from tipcast.runtime.streaming import LiveSafety, StreamingEstimator


def _streams(trials: Sequence[Trial], condition: str) -> Iterator[ReceivedStream]:
    seed = 0
    while True:
        for trial in trials:
            yield transmit(trial, condition, seed)
        seed += 1


def percentiles_us(ns: np.ndarray) -> dict[str, float]:
    us = np.asarray(ns, dtype=float) / 1e3
    if len(us) == 0:
        return {"n": 0, "p50_us": float("nan"), "p99_us": float("nan"), "max_us": float("nan")}
    return {"n": int(len(us)), "p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max()), "mean_us": float(us.mean())}


def time_ticks(estimator: Estimator, trials: Sequence[Trial], ticks: int = 10_000, condition: str = "c3",
               warmup: int = 200, key: bytes | None = None, safety: LiveSafety | None = None) -> dict:
    """Time ``ticks`` live ticks of ``estimator`` (after ``warmup`` untimed ones): estimate latency and
    tick work (see the module docstring), each as ``{"all", "received", "lost"}`` percentiles."""
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    total = ticks + warmup
    estimate_ns = np.empty(total, dtype=np.int64)
    cpu_ns = np.empty(total, dtype=np.int64)
    work_ns = np.empty(total, dtype=np.int64)
    got = np.empty(total, dtype=bool)
    i = 0
    for stream in _streams(trials, condition):
        # Datagrams are encoded before the clock runs: encoding is the sender's cost, not the patient's.
        frames, received = stream.trial.frames, stream.received
        datagrams = [encode(t, 0, frames[t], key) if received[t] else None for t in range(len(stream))]
        # key None: unauthenticated, which is safe here: the datagrams are this process's own, no socket.
        # The safe path is the user's own object, a Pipeline; the estimate alone is its receive + estimator.
        if safety is None:
            receiver = Receiver(StreamingEstimator(estimator), key=key, insecure=key is None)
            handle, tick, prepare = receiver.handle_datagram, receiver.tick, receiver.prepare
        else:
            pipe = Pipeline(estimator, safety.bound, safety.limits, adaptive=safety.adaptive, key=key)
            handle, tick, prepare = pipe.receive, pipe.tick, pipe.prepare
        for data in datagrams:
            if i == total:
                break
            start, cpu_start = clock(), cpu_clock()
            if data is not None:
                handle(data, 0)
            tick()
            ready, cpu_ready = clock(), cpu_clock()
            prepare()  # off the critical path: between this tick's estimate and the next tick
            estimate_ns[i] = ready - start
            cpu_ns[i] = cpu_ready - cpu_start
            work_ns[i] = clock() - start
            got[i] = data is not None
            i += 1
        if i == total:
            break
    got = got[warmup:]

    def split(ns: np.ndarray) -> dict:
        ns = ns[warmup:]
        return {"all": percentiles_us(ns), "received": percentiles_us(ns[got]),
                "lost": percentiles_us(ns[~got])}

    return {"estimate_latency": split(estimate_ns), "estimate_cpu": split(cpu_ns),
            "tick_work": split(work_ns)}


def bench(named: Sequence[tuple[str, str, Callable[[], Estimator]]], trials: Sequence[Trial],
          ticks: int = 10_000, condition: str = "c3", progress: Callable[[str], None] | None = None,
          safety: Callable[[], LiveSafety] | None = None) -> list[dict]:
    """``named``: (estimator name, backend, factory of a fitted estimator). One row per pair, and with
    ``safety`` (a factory of a fresh ``LiveSafety``) a second one timing estimate + radius + governor."""
    rows = []
    for name, backend, make in named:
        if progress:
            progress(f"{name} [{backend}]")
        for path in ("estimate",) if safety is None else ("estimate", "safe"):
            result = time_ticks(make(), trials, ticks=ticks, condition=condition,
                                safety=None if path == "estimate" else safety())
            rows.append({"estimator": name, "backend": backend, "path": path, "ticks": ticks,
                         "condition": condition, **result})
    return rows


def default_informer(train: Sequence[Trial], threads: int = 1) -> Estimator:
    """The default Informer (``tipcast.neural.registry.DEFAULTS``, default window) with untrained weights.

    Latency does not depend on the weights' values, so this times the default model without a checkpoint.
    """
    torch.manual_seed(0)
    fcfg = FeatureConfig()
    prior = DampedPrior()
    model = build_model("informer", fcfg)
    with torch.no_grad():  # the last layer starts at zero; make every layer do real arithmetic anyway
        for p in model.parameters():
            p.add_(0.02 * torch.randn_like(p))
    network = TrainedNetwork(model=model, feature_config=fcfg, stats=compute_stats(train, prior, fcfg),
                             prior=prior)
    return NeuralEstimator.from_parts(network, num_threads=threads, name="informer")


def format_rows(rows: Sequence[dict]) -> str:
    """A markdown table of the rows (microseconds): estimate latency (critical path), then tick work."""
    out = ["| estimator | backend | path | estimate p50 µs | estimate p99 µs | estimate max µs | "
           "estimate CPU p50 / p99 µs | "
           "work p50 µs | work p99 µs | work max µs | work p99 received / lost µs |",
           "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        e, w, c = r["estimate_latency"]["all"], r["tick_work"], r["estimate_cpu"]["all"]
        a = w["all"]
        path = {"estimate": "estimate", "safe": "+ radius + governor"}[r.get("path", "estimate")]
        out.append(f"| {r['estimator']} | {r['backend']} | {path} | {e['p50_us']:.1f} | {e['p99_us']:.1f} | "
                   f"{e['max_us']:.1f} | {c['p50_us']:.1f} / {c['p99_us']:.1f} | "
                   f"{a['p50_us']:.1f} | {a['p99_us']:.1f} | {a['max_us']:.1f} | "
                   f"{w['received']['p99_us']:.1f} / {w['lost']['p99_us']:.1f} |")
    return "\n".join(out)


__all__ = ["bench", "default_informer", "format_rows", "percentiles_us", "time_ticks"]
