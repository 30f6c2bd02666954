"""The demo's session: data, fitted estimator, channel trace, the live loopback run, the offline comparison.

Two offline references score the live run:
- the offline evaluation of the same estimator on the same channel trace (what ``tipcast evaluate``
  computes): live and offline differ only where loopback timing received a tick differently;
- the offline estimate of the *received pattern the live run actually had* (its receive mask and measured
  network features): this must equal the live estimates to float precision whatever the machine's load,
  which is what makes the live path testable on a busy machine.

``invariants`` are the bookkeeping identities of one run; they hold with foreign traffic on the port
(anyone on the host may send to it): such datagrams are counted by reason and inferred as
``foreign = datagrams read + kernel drops - genuine delivered - own garbage``. ``failures`` is what went
wrong for the surgeon (deadline misses, a crashed process, a miscount), the demo's exit status.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from tipcast.estimators import make_estimator
from tipcast.estimators.base import Estimator
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.kinematics.schema import DT
from tipcast.kinematics.trial import Trial
from tipcast.network import network_features, resolve_condition, simulate_trace
from tipcast.network.stream import ReceivedStream
from tipcast.protocol.metrics import compute_metrics
from tipcast.protocol.streams import fit_streams, training_stats
from tipcast.runtime.loopback import DemoConfig, run_loopback

#: The demo's default estimator (the neural checkpoint is used only when passed with ``--checkpoint``).
DEFAULT_ESTIMATOR = "damped-velocity"


def fit_estimator(name: str | None, checkpoint: str | None, train: list[Trial],
                  backend: str = "eager") -> Estimator:
    streams = fit_streams(train)
    if checkpoint is not None:
        # local: loading a checkpoint needs torch (and maybe onnxruntime); a classical demo never loads them
        from tipcast.runtime.export import load_neural_estimator

        # fit = the mean position and the plausibility gate only (the network is the checkpoint's)
        return load_neural_estimator(checkpoint, backend=backend).fit(streams)
    return make_estimator(name or DEFAULT_ESTIMATOR).fit(streams)


def pick_trial(trials: list[Trial], test: list[Trial], name: str | None) -> Trial:
    """The named trial, or the first test-user trial (fitting never saw it)."""
    if name is None:
        return test[0]
    by_name = {t.name: t for t in trials}
    if name not in by_name:
        raise ValueError(f"unknown trial {name!r}; e.g. {', '.join(t.name for t in test[:4])}")
    return by_name[name]


def _genuine(net: dict) -> int:
    return int(net.get("delivered", 0))


def foreign_datagrams(live: dict) -> int:
    """Datagrams on the port from neither the surgeon nor the demo's own garbage sender (read or dropped)."""
    rx, net = live["receiver"], live["network"]
    return rx["datagrams"] + (rx["kernel_drops"] or 0) - _genuine(net) - int(net.get("garbage_sent", 0))


def invariants(live: dict) -> dict[str, bool]:
    """The bookkeeping identities of one run (all True when nothing was miscounted)."""
    s, net, rx = live["surgeon"], live["network"], live["receiver"]
    accepted = rx["on_time"] + rx["late"]
    drops = rx["kernel_drops"] or 0
    # packets the plausibility gate refused: with a key, only genuine packets get that far (a sender bug,
    # a corrupt sensor, or an attacker holding the key), so they are part of what was delivered (a replay of
    # one, e.g. the demo's own garbage, is refused again, so they bound the delivered count from above only)
    implausible = rx.get("rejected_by_reason", {}).get("implausible", 0)
    checks = {
        "sent == lost in channel + delivered + undelivered":
            s.get("sent") == net.get("dropped", 0) + _genuine(net) + net.get("undelivered_at_shutdown", 0),
        "datagrams read == on time + late + rejected": rx["datagrams"] == accepted + rx["rejected"],
        "implausible == sum of the gate's reasons":
            implausible == sum(rx.get("implausible_by_reason", {}).values()),
        "read + kernel drops >= delivered + own garbage (foreign >= 0)": foreign_datagrams(live) >= 0,
    }
    if live["authenticated"]:  # only genuine packets can be accepted: each one is accounted for
        checks["sequence gaps == ticks - accepted"] = rx["sequence_gaps"] == live["n_ticks"] - accepted
        checks["accepted <= delivered <= accepted + implausible + kernel drops"] = (
            accepted <= _genuine(net) <= accepted + implausible + drops)
        checks["ticks with their packet == on time"] = int(live["received"].sum()) == rx["on_time"]
    return checks


def failures(summary: dict) -> list[str]:
    """What went wrong for the surgeon: deadline misses, a crashed or silent process, a miscount."""
    out = []
    if summary["deadline_misses"]:
        out.append(f"{summary['deadline_misses']} deadline misses")
    for role in ("surgeon", "network"):
        if "error" in summary[role]:
            out.append(f"{role} process: {summary[role]['error']}")
    out += [f"{name} exited with {code}" for name, code in summary["exit_codes"].items() if code != 0]
    out += [f"miscount: {name}" for name, ok in summary["counters_add_up"].items() if not ok]
    return out


def _offline_same_pattern(est: Estimator, trial: Trial, live: dict) -> np.ndarray:
    n = live["n_ticks"]
    stream = ReceivedStream(trial=dataclasses.replace(trial, frames=trial.frames[:n]),
                            received=live["received"], features=live["features"])
    return est.estimate(stream)


def _packets(live: dict) -> dict:
    rx, net = live["receiver"], live["network"]
    accepted = rx["on_time"] + rx["late"]
    implausible = rx["rejected_by_reason"].get("implausible", 0)  # genuine, with a key: see ``invariants``
    return {
        "sent": live["surgeon"].get("sent"), "lost_in_channel": net.get("dropped"),
        "delivered": net.get("delivered"), "received_on_time": rx["on_time"], "late": rx["late"],
        "lost_ticks": int(live["n_ticks"] - live["received"].sum()), "rejected": rx["rejected"],
        "rejected_by_reason": rx["rejected_by_reason"], "implausible_by_reason": rx["implausible_by_reason"],
        "clamped_estimates": rx["clamped"], "insane_send_times": rx["insane_send_times"],
        "garbage_sent": net.get("garbage_sent", 0),
        "garbage_by_kind": net.get("garbage_by_kind", {}), "foreign": foreign_datagrams(live),
        "sequence_gaps": rx["sequence_gaps"], "kernel_drops": rx["kernel_drops"],
        "genuine_lost_on_host": (max(0, _genuine(net) - accepted - implausible)
                                 if live["authenticated"] else None),
    }


def loopback_session(data: str | None = None, trial_name: str | None = None, condition: str = "c3",
                     task: str = "Knot_Tying", estimator: str | None = None, checkpoint: str | None = None,
                     backend: str = "eager", config: DemoConfig | None = None, trace_seed: int = 0,
                     on_listen: Callable | None = None) -> dict:
    """Everything ``tipcast demo`` reports, as a JSON-ready dict plus the arrays (key ``arrays``)."""
    config = config or DemoConfig()
    trials = load_or_synthesize(data, task)
    split = split_by_user(trials)
    trial = pick_trial(trials, split.test, trial_name)
    est = fit_estimator(estimator, checkpoint, split.train, backend)
    cfg = resolve_condition(condition)
    trace = simulate_trace(cfg, len(trial), trace_seed, trial.name)  # = transmit(trial, condition, seed)
    live = run_loopback(trial, est, trace.lost, trace.delay_s, cfg.deadline_s, config, on_listen)
    n = live["n_ticks"]

    offline_stream = ReceivedStream(trial=trial, received=trace.received, features=network_features(trace),
                                    condition=cfg.key, seed=trace_seed)
    offline = est.estimate(offline_stream)[:n]  # causal: the first n estimates only use the first n packets
    same = _offline_same_pattern(est, trial, live)
    mean, std = training_stats(split.train)
    truth = live["truth"]
    m_live = compute_metrics(truth, live["estimates"], live["received"], mean, std)
    m_off = compute_metrics(truth, offline, trace.received[:n], mean, std)
    counters = invariants(live)
    summary = {
        "trial": trial.name, "data": "synthetic" if data is None else str(data), "condition": cfg.key,
        "trace_seed": trace_seed, "estimator": est.name, "checkpoint": checkpoint,
        "seconds": n * DT, "ticks": n, "authenticated": live["authenticated"],
        "garbage_rate_per_s": config.garbage_rate, "playout_ms": live["playout_ms"],
        "budget_ms": live["budget_ms"],
        "rmse_lost_mm": m_live["rmse_lost_mm"], "rmse_all_mm": m_live["rmse_all_mm"],
        "offline_rmse_lost_mm": m_off["rmse_lost_mm"], "offline_rmse_all_mm": m_off["rmse_all_mm"],
        "live_vs_offline_max_abs_mm": float(np.abs(live["estimates"] - offline).max() * 1e3),
        "live_vs_same_pattern_max_abs_mm": float(np.abs(live["estimates"] - same).max() * 1e3),
        "ticks_received_differently_from_offline": int((live["received"] != trace.received[:n]).sum()),
        "deadline_misses": live["deadline_misses"],
        "packets": _packets(live), "socket": live["socket"],
        "counters_add_up": counters, "all_counters_add_up": all(counters.values()),
        "estimate_latency_ms": live["estimate_latency"], "tick_work_ms": live["tick_work"],
        "tick_lateness_ms": live["tick_lateness"], "packet_latency_ms": live["packet_latency"],
        "surgeon": live["surgeon"], "network": live["network"], "exit_codes": live["exit_codes"],
    }
    summary["failures"] = failures(summary)
    summary["arrays"] = {"truth": truth, "estimate": live["estimates"], "offline": offline,
                         "offline_same_pattern": same, "received": live["received"]}
    return summary


__all__ = ["DEFAULT_ESTIMATOR", "failures", "fit_estimator", "foreign_datagrams", "invariants",
           "loopback_session", "pick_trial"]
