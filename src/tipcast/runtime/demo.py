"""Loopback demo: surgeon process -> network process -> patient (this process), UDP on 127.0.0.1 only.

- The **surgeon** replays a trial at 30 Hz: packet t (``runtime.packet`` format) leaves at t0 + t/30.
- The **network** applies one realisation of the channel, ``tipcast.network.simulate_trace(condition,
  len(trial), seed, trial.name)``, the very trace ``transmit`` uses offline: the k-th datagram from the
  surgeon is dropped if the trace loses packet k (netem draws per packet in arrival order, so does this),
  else held for its delay and forwarded; jitter reorders packets as it would on a real path. With
  ``garbage_rate`` it also sends that many bad datagrams per second (``runtime.garbage``) to the patient.
- The **patient** runs the ``Receiver`` + ``StreamingEstimator`` on its own 30 Hz clock: tick t fires at
  t0 + t/30 + playout, hands packet t (if it is there) or None to the estimator and records the estimate.
  A tick misses its deadline if its estimate is ready later than ``budget_s`` after the tick's time.
  Right after the estimate it calls ``Receiver.prepare`` (a neural estimator's forecast for the next tick),
  so the summary reports the estimate latency (tick -> estimate) and the tick work (estimate + prepare).

The patient is the demo's own process, so the estimator (torch or ONNX Runtime sessions included) never
has to be pickled. Every loop has a deadline; children are joined with a timeout and terminated if they
overrun; sockets have timeouts and are closed. Nothing outlives ``run_demo``.
"""

from __future__ import annotations

import heapq
import logging
import multiprocessing as mp
import select
import socket
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from tipcast.estimators.base import Estimator
from tipcast.io import save_figure
from tipcast.kinematics.schema import DT
from tipcast.kinematics.trial import Trial
from tipcast.runtime.garbage import garbage_kinds, make_garbage
from tipcast.runtime.packet import encode
from tipcast.runtime.receiver import Receiver
from tipcast.runtime.streaming import StreamingEstimator

log = logging.getLogger(__name__)

NS = 1_000_000_000
TICK_NS = round(DT * NS)
LOOPBACK = "127.0.0.1"
#: Transport + scheduling allowance added to the playout delay of a channel *without* a deadline (nothing is
#: late offline there): a live packet also crosses two loopback hops and two process wake-ups (p99 ~5 ms on a
#: loaded 2-core machine).
LOOPBACK_MARGIN_S = 0.010
#: With a deadline D the playout is D + this: any margin also admits packets with delay in (D, D + margin]
#: that the offline model counts late, so it is kept small (the live/offline mismatch is reported).
DEADLINE_MARGIN_S = 0.001
#: At most this many datagrams are read per wake-up, so a flood cannot hold a tick back.
MAX_BURST = 256


@dataclass(frozen=True)
class DemoConfig:
    """How the demo runs (the trial, estimator and channel trace are given separately)."""

    seconds: float = 20.0
    port: int = 0  # patient UDP port on 127.0.0.1 (0: any free port)
    key: bytes | None = None  # shared HMAC key (None: packets are not authenticated)
    garbage_rate: float = 0.0  # bad datagrams per second sent to the patient's port by the network process
    playout_s: float | None = None  # None: the channel's deadline (or max delay) + LOOPBACK_MARGIN_S
    budget_s: float = DT  # an estimate must be ready within this long after its tick (next tick by default)
    startup_timeout_s: float = 60.0
    seed: int = 0  # garbage randomness


def _wait_until(deadline_ns: int) -> None:
    while (rem := deadline_ns - time.monotonic_ns()) > 0:
        time.sleep(min(rem / NS, 0.05))


def _surgeon(sock: socket.socket, dest: tuple[str, int], frames: np.ndarray, key: bytes | None,
             t0_ns: Any, ready: Any, go: Any, results: Any, timeout_s: float) -> None:
    """Send frame t at t0 + t/30 (a sleep per packet; lateness is measured, not assumed)."""
    ready.set()
    if not go.wait(timeout_s):
        results.put(("surgeon", {"error": "no start signal"}))
        return
    t0 = t0_ns.value
    sent, lateness = 0, []
    for t in range(len(frames)):
        due = t0 + t * TICK_NS
        _wait_until(due)
        now = time.monotonic_ns()
        lateness.append(now - due)
        sock.sendto(encode(t, now, frames[t], key), dest)
        sent += 1
    sock.close()
    results.put(("surgeon", {"sent": sent, "send_lateness_ms_p99": float(np.percentile(lateness, 99) / 1e6)
                             if lateness else 0.0}))


def _network(sock: socket.socket, dest: tuple[str, int], lost: np.ndarray, delay_s: np.ndarray, n: int,
             key: bytes | None, garbage_rate: float, seed: int, t0_ns: Any, ready: Any, go: Any, done: Any,
             results: Any, timeout_s: float) -> None:
    """Drop / delay the surgeon's datagrams per the trace, forward them to ``dest``; inject garbage."""
    ready.set()
    if not go.wait(timeout_s):
        results.put(("network", {"error": "no start signal"}))
        return
    t0 = t0_ns.value
    rng = np.random.default_rng(seed)
    end = t0 + n * TICK_NS
    hard_deadline = end + round((float(np.max(delay_s, initial=0.0)) + 2.0) * NS)
    kinds = garbage_kinds(key)
    # Poisson garbage times over the stream's duration
    n_garbage = int(rng.poisson(garbage_rate * n * DT)) if garbage_rate > 0 else 0
    garbage_at = sorted((t0 + rng.integers(0, max(n, 1) * TICK_NS, n_garbage)).tolist())
    heap: list[tuple[int, int, bytes]] = []
    k = dropped = delivered = extra = 0
    garbage_sent: dict[str, int] = {}
    last_delivered: bytes | None = None
    sock.settimeout(0.0)
    while time.monotonic_ns() < hard_deadline:
        now = time.monotonic_ns()
        while heap and heap[0][0] <= now:
            _, _, data = heapq.heappop(heap)
            sock.sendto(data, dest)
            delivered += 1
            last_delivered = data
        while garbage_at and garbage_at[0] <= now and last_delivered is not None:
            garbage_at.pop(0)
            kind = kinds[int(rng.integers(0, len(kinds)))]
            sock.sendto(make_garbage(kind, last_delivered, rng, key), dest)
            garbage_sent[kind] = garbage_sent.get(kind, 0) + 1
        if k >= n and not heap and (not garbage_at or now > end):
            break
        wake = min(hard_deadline, heap[0][0] if heap else hard_deadline,
                   garbage_at[0] if garbage_at else hard_deadline)
        readable, _, _ = select.select([sock], [], [], max(0.0, min(wake - now, 0.05 * NS) / NS))
        if not readable:
            continue
        for _ in range(MAX_BURST):
            try:
                data = sock.recv(65536)
            except BlockingIOError:
                break
            arrival = time.monotonic_ns()
            if k >= n:
                extra += 1  # not part of the trace (should not happen): forwarded untouched
                heapq.heappush(heap, (arrival, -1, data))
            elif lost[k]:
                dropped += 1
            else:
                heapq.heappush(heap, (arrival + round(delay_s[k] * NS), k, data))
            k += 1
    undelivered = len(heap)
    done.set()
    sock.close()
    results.put(("network", {"from_surgeon": k, "dropped": dropped, "delivered": delivered,
                             "undelivered_at_shutdown": undelivered, "extra": extra,
                             "garbage_sent": sum(garbage_sent.values()),
                             "garbage_by_kind": dict(sorted(garbage_sent.items()))}))


def _percentiles(values_ns: np.ndarray) -> dict[str, float]:
    if len(values_ns) == 0:
        return {"p50_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan")}
    v = np.asarray(values_ns, dtype=float) / 1e6
    return {"p50_ms": float(np.percentile(v, 50)), "p99_ms": float(np.percentile(v, 99)),
            "max_ms": float(v.max())}


def _drain(sock: socket.socket, receiver: Receiver, latencies: list[float]) -> None:
    for _ in range(MAX_BURST):
        try:
            data = sock.recv(65536)
        except BlockingIOError:
            return
        if receiver.handle_datagram(data, time.monotonic_ns()) in ("on_time", "late"):
            latencies.append(receiver.last_latency_s)


def playout_delay(deadline_s: float | None, delay_s: np.ndarray) -> float:
    """Patient playout delay: the channel's deadline, else its largest delay, plus the loopback margin."""
    if deadline_s is not None:
        return deadline_s + DEADLINE_MARGIN_S
    return float(np.max(delay_s, initial=0.0)) + LOOPBACK_MARGIN_S


def run_demo(trial: Trial, estimator: Estimator, lost: np.ndarray, delay_s: np.ndarray,
             deadline_s: float | None, config: DemoConfig) -> dict:
    """Run surgeon -> network -> patient for ``config.seconds`` of ``trial``; return estimates and counters.

    ``lost`` / ``delay_s`` / ``deadline_s``: the channel trace for the trial's packets (``ChannelTrace``).
    """
    n = min(len(trial), max(1, int(round(config.seconds / DT))))
    delay_s = np.nan_to_num(np.asarray(delay_s, dtype=float)[:n], nan=0.0)  # a trace has nan where lost
    lost = np.asarray(lost, dtype=bool)[:n]
    frames = np.ascontiguousarray(trial.frames[:n])
    playout_s = config.playout_s if config.playout_s is not None else playout_delay(deadline_s, delay_s[:n])
    ctx = mp.get_context("spawn")  # no fork of a process that may hold torch / ORT threads
    patient = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    net_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    surgeon_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    procs: list[Any] = []
    try:
        patient.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        patient.bind((LOOPBACK, config.port))
        net_sock.bind((LOOPBACK, 0))
        surgeon_sock.bind((LOOPBACK, 0))
        patient.setblocking(False)
        t0_ns = ctx.Value("q", 0)
        go, done = ctx.Event(), ctx.Event()
        ready_s, ready_n = ctx.Event(), ctx.Event()
        results = ctx.Queue()
        timeout = config.startup_timeout_s
        procs = [
            ctx.Process(target=_surgeon, name="tipcast-surgeon", daemon=True,
                        args=(surgeon_sock, net_sock.getsockname(), frames, config.key, t0_ns, ready_s, go,
                              results, timeout)),
            ctx.Process(target=_network, name="tipcast-network", daemon=True,
                        args=(net_sock, patient.getsockname(), lost[:n], delay_s[:n], n, config.key,
                              config.garbage_rate, config.seed, t0_ns, ready_n, go, done, results, timeout)),
        ]
        for p in procs:
            p.start()
        surgeon_sock.close()  # the children hold their own copies now
        net_sock.close()
        start_deadline = time.monotonic() + timeout
        while not (ready_s.is_set() and ready_n.is_set()):
            dead = [p.name for p in procs if not p.is_alive()]
            if dead:
                raise RuntimeError(f"demo process(es) {', '.join(dead)} died while starting "
                                   "(see their stderr)")
            if time.monotonic() > start_deadline:
                raise RuntimeError(f"demo processes did not start within {timeout} s")
            time.sleep(0.01)
        t0 = time.monotonic_ns() + round(0.2 * NS)  # a little slack so nobody starts late
        t0_ns.value = t0
        go.set()

        receiver = Receiver(StreamingEstimator(estimator, capacity=256), key=config.key)
        estimates = np.empty((n, 6))
        received = np.zeros(n, dtype=bool)
        compute_ns = np.empty(n, dtype=np.int64)  # estimate latency: tick() only
        work_ns = np.empty(n, dtype=np.int64)  # tick work: tick() + prepare()
        lateness_ns = np.empty(n, dtype=np.int64)
        latencies: list[float] = []
        playout_ns = round(playout_s * NS)
        budget_ns = round(config.budget_s * NS)
        for t in range(n):
            due = t0 + t * TICK_NS + playout_ns
            while (rem := due - time.monotonic_ns()) > 0:
                if select.select([patient], [], [], rem / NS)[0]:
                    _drain(patient, receiver, latencies)
            _drain(patient, receiver, latencies)  # what was queued at the deadline
            start = time.perf_counter_ns()
            estimates[t] = receiver.tick()
            compute_ns[t] = time.perf_counter_ns() - start
            lateness_ns[t] = time.monotonic_ns() - due  # when the estimate was ready (before prepare)
            received[t] = receiver.streaming.last_received
            # Off the critical path, inside this frame: e.g. a neural estimator's forecast for tick t+1.
            receiver.prepare()
            work_ns[t] = time.perf_counter_ns() - start
        # After the last tick: count the stragglers (late packets, garbage) until the network is done.
        drain_deadline = time.monotonic_ns() + round((float(np.max(delay_s[:n], initial=0.0)) + 3.0) * NS)
        while time.monotonic_ns() < drain_deadline:
            if select.select([patient], [], [], 0.02)[0]:
                _drain(patient, receiver, latencies)
            elif done.is_set():
                break
        parts: dict[str, dict] = {}
        for _ in procs:
            try:
                role, info = results.get(timeout=5.0)
            except Exception:  # queue.Empty: a child died; reported below, never hangs the demo
                break
            parts[role] = info
    finally:
        for p in procs:
            if p.pid is None:  # never started
                continue
            p.join(timeout=5.0)
            if p.is_alive():
                log.warning("terminating %s (overran its deadline)", p.name)
                p.terminate()
                p.join(timeout=2.0)
        for s in (patient, net_sock, surgeon_sock):
            s.close()

    misses = int((lateness_ns > budget_ns).sum())
    return {
        "n_ticks": n, "playout_ms": playout_s * 1e3, "budget_ms": config.budget_s * 1e3,
        "estimates": estimates, "received": received, "truth": trial.psm_position[:n],
        "deadline_misses": misses,
        "estimate_latency": _percentiles(compute_ns),
        "tick_work": _percentiles(work_ns),
        "tick_lateness": _percentiles(np.maximum(lateness_ns, 0)),
        "packet_latency": _percentiles(np.asarray(latencies) * NS),
        "receiver": receiver.stats.as_dict(),
        "surgeon": parts.get("surgeon", {"error": "no report"}),
        "network": parts.get("network", {"error": "no report"}),
    }


def check_counters(result: dict) -> dict[str, bool]:
    """The bookkeeping identities of one run (all True when nothing was miscounted)."""
    s, net, rx = result["surgeon"], result["network"], result["receiver"]
    genuine = net.get("delivered", -1)  # genuine packets forwarded (garbage is counted apart)
    return {
        "sent == dropped + delivered + undelivered": s.get("sent") == net.get("dropped", 0) + genuine
        + net.get("undelivered_at_shutdown", 0),
        "datagrams == delivered + garbage": rx["datagrams"] == genuine + net.get("garbage_sent", 0),
        "delivered == on_time + late": genuine == rx["on_time"] + rx["late"],
        "rejected == garbage": rx["rejected"] == net.get("garbage_sent", 0),
        "ticks == on_time + dropped + late": result["n_ticks"] == rx["on_time"] + net.get("dropped", 0)
        + rx["late"],
    }


# -------------------------------------------------------------------------------------------------------
# The whole session the CLI runs: data, fitted estimator, channel trace, live run, offline comparison.


def _fit_estimator(name: str | None, checkpoint: str | None, train: list[Trial],
                   backend: str = "eager") -> Estimator:
    from tipcast.protocol.streams import fit_streams

    streams = fit_streams(train)
    if checkpoint is not None:
        from tipcast.runtime.export import load_neural_estimator

        return load_neural_estimator(checkpoint, backend=backend).fit(streams)  # fit = the mean position only
    from tipcast.estimators import make_estimator

    return make_estimator(name or DEFAULT_ESTIMATOR).fit(streams)


#: The demo's default estimator (the neural checkpoint is used only when passed with ``--checkpoint``).
DEFAULT_ESTIMATOR = "damped-velocity"


def loopback_session(data: str | None = None, trial_name: str | None = None, condition: str = "c3",
                     task: str = "Knot_Tying",
                     estimator: str | None = None, checkpoint: str | None = None,
                     backend: str = "eager", config: DemoConfig | None = None, trace_seed: int = 0) -> dict:
    """Everything ``tipcast demo`` reports, as a JSON-ready dict plus the arrays (keys ``arrays``)."""
    from tipcast.kinematics import load_or_synthesize, split_by_user
    from tipcast.network import network_features, resolve_condition, simulate_trace
    from tipcast.network.stream import ReceivedStream
    from tipcast.protocol.metrics import compute_metrics
    from tipcast.protocol.streams import training_stats

    config = config or DemoConfig()
    trials = load_or_synthesize(data, task)
    split = split_by_user(trials)
    by_name = {t.name: t for t in trials}
    if trial_name is None:
        trial = split.test[0]  # a test user's trial: fitting never saw it
    elif trial_name in by_name:
        trial = by_name[trial_name]
    else:
        raise ValueError(f"unknown trial {trial_name!r}; e.g. {', '.join(t.name for t in split.test[:4])}")
    est = _fit_estimator(estimator, checkpoint, split.train, backend)
    cfg = resolve_condition(condition)
    trace = simulate_trace(cfg, len(trial), trace_seed, trial.name)  # = transmit(trial, condition, seed)
    live = run_demo(trial, est, trace.lost, trace.delay_s, cfg.deadline_s, config)
    n = live["n_ticks"]

    # The offline evaluation of the same estimator on the same trace (what `tipcast evaluate` computes).
    offline_stream = ReceivedStream(trial=trial, received=trace.received, features=network_features(trace),
                                    condition=cfg.key, seed=trace_seed)
    offline = est.estimate(offline_stream)[:n]  # causal: the first n estimates only use the first n packets
    mean, std = training_stats(split.train)
    truth = live["truth"]
    m_live = compute_metrics(truth, live["estimates"], live["received"], mean, std)
    m_off = compute_metrics(truth, offline, trace.received[:n], mean, std)
    counters = check_counters(live)
    rx, net = live["receiver"], live["network"]
    summary = {
        "trial": trial.name, "data": "synthetic" if data is None else str(data), "condition": cfg.key,
        "trace_seed": trace_seed, "estimator": est.name, "checkpoint": checkpoint,
        "seconds": n * DT, "ticks": n, "authenticated": config.key is not None,
        "garbage_rate_per_s": config.garbage_rate, "playout_ms": live["playout_ms"],
        "budget_ms": live["budget_ms"],
        "rmse_lost_mm": m_live["rmse_lost_mm"], "rmse_all_mm": m_live["rmse_all_mm"],
        "offline_rmse_lost_mm": m_off["rmse_lost_mm"], "offline_rmse_all_mm": m_off["rmse_all_mm"],
        "live_vs_offline_max_abs_mm": float(np.abs(live["estimates"] - offline).max() * 1e3),
        "ticks_received_differently_from_offline": int((live["received"] != trace.received[:n]).sum()),
        "deadline_misses": live["deadline_misses"],
        "packets": {
            "sent": live["surgeon"].get("sent"), "lost_in_channel": net.get("dropped"),
            "delivered": net.get("delivered"), "received_on_time": rx["on_time"], "late": rx["late"],
            "lost_ticks": int(n - live["received"].sum()), "rejected": rx["rejected"],
            "rejected_by_reason": rx["rejected_by_reason"], "garbage_sent": net.get("garbage_sent", 0),
            "garbage_by_kind": net.get("garbage_by_kind", {}),
        },
        "counters_add_up": counters, "all_counters_add_up": all(counters.values()),
        "estimate_latency_ms": live["estimate_latency"], "tick_work_ms": live["tick_work"],
        "tick_lateness_ms": live["tick_lateness"],
        "packet_latency_ms": live["packet_latency"],
        "surgeon": live["surgeon"], "network": net,
    }
    summary["arrays"] = {"truth": truth, "estimate": live["estimates"], "offline": offline,
                         "received": live["received"]}
    return summary


def format_summary(s: dict) -> str:
    """The end-of-run report, human-readable."""
    p = s["packets"]

    def pct(d: dict) -> str:
        return f"p50 {d['p50_ms']:.3f} ms  p99 {d['p99_ms']:.3f} ms  max {d['max_ms']:.3f} ms"

    reasons = ", ".join(f"{k} {v}" for k, v in p["rejected_by_reason"].items()) or "none"
    lines = [
        f"tipcast demo: {s['trial']} ({s['data']}), condition {s['condition']} "
        f"(trace seed {s['trace_seed']}), "
        f"estimator {s['estimator']}, {s['ticks']} ticks = {s['seconds']:.1f} s, "
        f"{'HMAC-SHA256' if s['authenticated'] else 'no HMAC'}, playout {s['playout_ms']:.1f} ms",
        f"  RMSE lost ticks  {s['rmse_lost_mm']:.3f} mm   "
        f"(offline, same trace: {s['offline_rmse_lost_mm']:.3f} mm)",
        f"  RMSE all ticks   {s['rmse_all_mm']:.3f} mm   "
        f"(offline, same trace: {s['offline_rmse_all_mm']:.3f} mm)",
        f"  live vs offline: max |diff| {s['live_vs_offline_max_abs_mm']:.2e} mm, "
        f"{s['ticks_received_differently_from_offline']} ticks received differently",
        f"  deadline misses  {s['deadline_misses']} / {s['ticks']} "
        f"(budget {s['budget_ms']:.1f} ms after each tick)",
        f"  packets: sent {p['sent']}, lost in channel {p['lost_in_channel']}, received on time "
        f"{p['received_on_time']}, late {p['late']}, lost ticks {p['lost_ticks']}",
        f"  garbage sent {p['garbage_sent']}; rejected {p['rejected']} ({reasons})",
        f"  counters add up: {'yes' if s['all_counters_add_up'] else 'NO ' + str(s['counters_add_up'])}",
        f"  estimate latency   {pct(s['estimate_latency_ms'])}   (tick -> estimate, the critical path)",
        f"  tick work          {pct(s['tick_work_ms'])}   (estimate + prepare, all compute of a tick)",
        f"  tick lateness      {pct(s['tick_lateness_ms'])}",
        f"  packet latency     {pct(s['packet_latency_ms'])}",
    ]
    return "\n".join(lines)


def plot_summary(s: dict, path: str) -> None:
    """Truth vs live estimate per PSM coordinate, lost ticks shaded; written atomically."""

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tipcast.kinematics.schema import TARGET_NAMES

    a = s["arrays"]
    t = np.arange(len(a["truth"])) * DT
    fig, axes = plt.subplots(6, 1, figsize=(10, 11), sharex=True)
    lost = ~a["received"]
    for i, ax in enumerate(axes):
        ax.plot(t, a["truth"][:, i] * 1e3, lw=1.2, label="truth")
        ax.plot(t, a["estimate"][:, i] * 1e3, lw=0.9, ls="--", label="live estimate")
        ax.fill_between(t, 0, 1, where=lost, transform=ax.get_xaxis_transform(), color="0.85", lw=0)
        ax.set_ylabel(f"{TARGET_NAMES[i]}\n(mm)", fontsize=8)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{s['trial']} · {s['condition']} · {s['estimator']} · RMSE lost "
                      f"{s['rmse_lost_mm']:.2f} mm (grey: lost ticks)", fontsize=9)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


__all__ = ["DEFAULT_ESTIMATOR", "LOOPBACK_MARGIN_S", "DemoConfig", "check_counters", "format_summary",
           "loopback_session", "playout_delay", "plot_summary", "run_demo"]
