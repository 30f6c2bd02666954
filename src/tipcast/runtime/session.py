"""The demo's session: data, fitted estimator, channel trace, the live loopback run, the offline comparison.

Two offline references score the live run:
- the offline evaluation of the same estimator on the same channel trace (what ``tipcast evaluate``
  computes): live and offline differ only where loopback timing received a tick differently;
- the offline estimate of the *received pattern the live run actually had* (its receive mask and measured
  network features): this must equal the live estimates to float precision whatever the machine's load,
  which is what makes the live path testable on a busy machine.

Safe output: the bound is calibrated once at start-up on the task's validation user C (fresh traces of
all nine conditions, seeds ``CAL_SEEDS``, as ``tipcast.safety`` does offline; never on the test users) or
read from ``calibration.json`` beside a checkpoint (the bare network's bound, so only with ``bare``: the
default ``combined`` around the network is calibrated at start-up); the governor's limits come from the
training users.
The live run reports the time in each governor state, the live coverage of the bound on lost ticks and
the command stream's max step and limit violations (a violation is a failure).

``invariants`` are the bookkeeping identities of one run; they hold with foreign traffic on the port
(anyone on the host may send to it): such datagrams are counted by reason and inferred as
``foreign = datagrams read + kernel drops - genuine delivered - own garbage``. Foreign datagrams may be
genuine too (replays of captured ones, with a key the only way to be accepted): a replay of a packet the
channel dropped may be the first copy the patient gets and be used (once), and one that comes first
displaces the network's own copy (then ``replayed``), so the identities bound the accepted count by the
delivered plus the foreign datagrams, and the delivered by the accepted plus the displaced ones: replays
are counted, and change neither the identities nor the exit status. ``failures`` is what went wrong for
the patient and its surgeon (deadline misses, a broken limit, a crashed process, a miscount of its own
counters), the demo's exit status; nothing another process sends can add to it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from tipcast.estimators import make_estimator
from tipcast.estimators.base import Estimator
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.kinematics.splits import Split
from tipcast.kinematics.trial import Trial
from tipcast.network import CONDITIONS, network_features, resolve_condition, simulate_trace
from tipcast.network.stream import ReceivedStream
from tipcast.protocol.metrics import compute_metrics
from tipcast.protocol.streams import fit_streams, training_stats
from tipcast.runtime.loopback import DemoConfig, run_loopback
from tipcast.runtime.pipeline import Pipeline
from tipcast.runtime.streaming import LiveSafety
from tipcast.safety import STATES, ConformalBound, Limits
from tipcast.safety.calibration import (
    CAL_SEEDS,
    calibrate_bound,
    calibration_limits,
    calibration_path,
    load_calibration,
)
from tipcast.safety.evaluate import SafetyTrace, governor_metrics, interval_metrics

#: The demo's default estimator without ``--checkpoint``; with one, the default is ``combined`` around its
#: network (``bare=True``: the network alone).
DEFAULT_ESTIMATOR = "damped-velocity"


def fit_estimator(name: str | None, checkpoint: str | None, train: list[Trial],
                  backend: str = "eager", val: list[Trial] | None = None, bare: bool = False) -> Estimator:
    """The demo's fitted estimator: a classical one by name, or a checkpoint's network — by default inside
    ``combined`` (with damped velocity; its weights' settings fitted on ``val``, the
    validation user's streams), ``bare`` the network alone."""
    streams = fit_streams(train)
    if checkpoint is not None:
        # local: loading a checkpoint needs torch (and maybe onnxruntime); a classical demo never loads them
        from tipcast.runtime.export import load_neural_estimator

        # fit = the mean position and the plausibility gate only (the network is the checkpoint's)
        neural = load_neural_estimator(checkpoint, backend=backend).fit(streams)
        if bare:
            return neural
        weights = fit_streams(val) if val else None
        return make_estimator("combined", neural=neural).fit(streams, weight_streams=weights)  # type: ignore
    return make_estimator(name or DEFAULT_ESTIMATOR).fit(streams)


def calibrate_live(est: Estimator, split: Split, checkpoint: str | None = None,
                   alpha: float = 0.05) -> tuple[ConformalBound, Limits, str]:
    """The bound, the governor's limits and where the calibration came from (for the report).

    The bound's shadow reference is damped velocity: the estimator's own law if it is one, else a damped
    velocity fitted on the same training streams. Calibrated on validation user C only.
    """
    path = None if checkpoint is None else calibration_path(checkpoint)
    if path is not None and path.is_file():
        bound, doc = load_calibration(path)
        limits = calibration_limits(doc)
        return bound, limits if limits is not None else Limits.from_trials(split.train), str(path)
    bound = calibrate_bound(est, split, alpha)
    users = ",".join(sorted({t.user for t in split.val}))
    n = len(CONDITIONS) * len(CAL_SEEDS) * len(split.val)
    source = f"user {users}, {n} streams (calibrated at start-up)"
    return bound, Limits.from_trials(split.train), source


def safety_summary(live: dict, safety: LiveSafety, same_pattern: SafetyTrace) -> dict:
    """The live bound and command: time per governor state, coverage on lost ticks, max step, violations,
    and the same computed offline on the live receive pattern (must agree to float precision)."""
    rec, truth = live["received"], live["truth"]
    trace = SafetyTrace(live["estimates"], live["radius"], live["command"], live["state"])
    m = interval_metrics([truth], [trace], [rec], alpha=safety.bound.alpha, rate_hz=safety.bound.rate_hz)
    g = governor_metrics([truth], [trace], [rec], safety.limits)
    n_pairs = live["state"].size
    dt = safety.limits.dt  # the ticks' period (the limits' rate: the trial's)
    seconds = {name: float((live["state"] == code).sum() * dt / 2) for code, name in enumerate(STATES)}
    finite = np.isfinite(live["radius"]) & np.isfinite(same_pattern.radius)  # ∞ before the first packet
    radius_diff = np.abs(live["radius"][finite] - same_pattern.radius[finite])
    return {
        "alpha": safety.bound.alpha, "adaptive": safety.adaptive, "r_max_mm": 1e3 * safety.governor.r_max,
        "state_seconds": seconds,  # per arm on average (each tick has a state per arm)
        "state_fraction": {k: v / (n_pairs * dt / 2) for k, v in seconds.items()},
        "coverage_lost": m["coverage_lost"], "radius_mean_mm": m["radius_mean_mm"],
        "coverage_by_gap": m["coverage_by_gap"],
        "cmd_max_step_mm": g["cmd_max_step_mm"], "truth_step_p999_mm": g["truth_step_p999_mm"],
        "limit_violations": g["limit_violations"], "cmd_rmse_lost_mm": g["cmd_rmse_lost_mm"],
        "raw_rmse_lost_mm": g["raw_rmse_lost_mm"], "held_fraction": g["held_fraction"],
        "limits": safety.limits.to_dict(),
        "live_vs_same_pattern_radius_max_abs_mm":
            float(radius_diff.max(initial=0.0) * 1e3),
        "live_vs_same_pattern_command_max_abs_mm":
            float(np.abs(live["command"] - same_pattern.command).max(initial=0.0) * 1e3),
    }


def offline_safety(stream: ReceivedStream, estimates: np.ndarray, safety: LiveSafety,
                   tables: np.ndarray | None = None, scales: np.ndarray | None = None) -> SafetyTrace:
    """Bound and governor stepped offline over ``estimates`` of ``stream`` (the order ``run_safety`` uses);
    ``tables``: the estimator's ``lost_tables`` of the stream, which a bound with feedback "own" needs;
    ``scales``: its ``error_scale_tables``, which a bound with an error head needs."""
    safety.reset()
    frames, received = stream.trial.frames, stream.received
    own, scaled = safety.bound.feedback == "own", safety.bound.scaled
    if own and tables is None:
        raise ValueError("offline_safety: the bound's feedback 'own' needs the estimator's lost tables")
    if scaled and scales is None:
        raise ValueError("offline_safety: the bound's error head needs the estimator's error scales")
    ticks = []
    for t in range(len(stream)):
        frame = frames[t] if received[t] else None
        ticks.append(safety.step(frame, estimates[t]))
        if (own or scaled) and frame is not None:
            safety.bound.supply_table(tables[t] if own else None, scales[t] if scaled else None)
    return SafetyTrace(estimates, np.stack([x.radius for x in ticks]), np.stack([x.command for x in ticks]),
                       np.stack([x.state for x in ticks]))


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
    by_reason = rx.get("rejected_by_reason", {})
    implausible = by_reason.get("implausible", 0)
    # genuine copies a foreign copy of the same number came before (or that the window had left behind)
    displaced = sum(by_reason.get(k, 0) for k in ("replayed", "too_old", "too_early"))
    foreign = max(0, foreign_datagrams(live))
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
        checks["accepted <= delivered + foreign"] = accepted <= _genuine(net) + foreign
        checks["delivered <= accepted + implausible + displaced + kernel drops"] = (
            _genuine(net) <= accepted + implausible + displaced + drops)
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
    violations = summary.get("safety", {}).get("limit_violations", 0)
    if violations:
        out.append(f"{violations} ticks of the command break a limit")
    return out


def _same_pattern_stream(trial: Trial, live: dict) -> ReceivedStream:
    n = live["n_ticks"]
    return ReceivedStream(trial=dataclasses.replace(trial, frames=trial.frames[:n]),
                          received=live["received"], features=live["features"])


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
        "replayed": rx["rejected_by_reason"].get("replayed", 0), "too_old": rx["rejected_by_reason"].get(
            "too_old", 0), "rejected_by_kind": rx.get("rejected_by_kind", {}),
        "sequence_gaps": rx["sequence_gaps"], "kernel_drops": rx["kernel_drops"],
        "genuine_lost_on_host": (max(0, _genuine(net) - accepted - implausible
                                        - rx["rejected_by_reason"].get("replayed", 0))
                                 if live["authenticated"] else None),
    }


def loopback_session(data: str | None = None, trial_name: str | None = None, condition: str = "c3",
                     task: str = "Knot_Tying", estimator: str | None = None, checkpoint: str | None = None,
                     backend: str = "eager", config: DemoConfig | None = None, trace_seed: int = 0,
                     on_listen: Callable | None = None, adaptive: bool = True, alpha: float = 0.05,
                     r_max_mm: float | None = None,
                     on_calibrate: Callable[[str], None] | None = None, bare: bool = False) -> dict:
    """Everything ``tipcast demo`` reports, as a JSON-ready dict plus the arrays (key ``arrays``).

    ``adaptive``: the bound's online update; ``alpha``: its miss rate (when calibrated here);
    ``r_max_mm``: the governor's hold threshold (None: its default); ``on_calibrate(source)`` is told
    where the calibration came from before the run starts. With ``checkpoint`` the estimator is ``combined``
    around its network (``bare``: the network alone, with the checkpoint's calibration.json)."""
    config = config or DemoConfig()
    trials = load_or_synthesize(data, task)
    split = split_by_user(trials)
    trial = pick_trial(trials, split.test, trial_name)
    est = fit_estimator(estimator, checkpoint, split.train, backend, val=split.val, bare=bare)
    # a checkpoint's calibration.json is its bare network's bound: the combination is calibrated on its own
    bound, limits, source = calibrate_live(est, split, checkpoint if bare else None, alpha)
    if on_calibrate is not None:
        on_calibrate(source)
    r_max = None if r_max_mm is None else r_max_mm / 1e3
    pipeline = Pipeline(est, bound, limits, adaptive=adaptive, r_max=r_max, rate_hz=trial.rate_hz)
    safety = pipeline.safety
    cfg = resolve_condition(condition)
    trace = simulate_trace(cfg, len(trial), trace_seed, trial.name)  # = transmit(trial, condition, seed)
    live = run_loopback(trial, pipeline, trace.lost, trace.delay_s, cfg.deadline_s, config, on_listen)
    n = live["n_ticks"]

    offline_stream = ReceivedStream(trial=trial, received=trace.received,
                                    features=network_features(trace, trial.rate_hz), condition=cfg.key,
                                    seed=trace_seed)
    offline = est.estimate(offline_stream)[:n]  # causal: the first n estimates only use the first n packets
    same_stream = _same_pattern_stream(trial, live)
    same = est.estimate(same_stream)
    # a fresh copy of the calibration: the live run's online update has moved its own copy's θ
    same_tables, same_scales = est.lost_tables_and_scales(same_stream, bound.reference.horizon,
                                                          scales=bound.scaled)
    same_safe = offline_safety(same_stream, same, LiveSafety(bound, limits, adaptive, r_max),
                               same_tables if bound.feedback == "own" else None, same_scales)
    mean, std = training_stats(split.train)
    truth = live["truth"]
    m_live = compute_metrics(truth, live["estimates"], live["received"], mean, std, trial.rate_hz)
    m_off = compute_metrics(truth, offline, trace.received[:n], mean, std, trial.rate_hz)
    counters = invariants(live)
    summary = {
        "trial": trial.name, "data": "synthetic" if data is None else str(data), "condition": cfg.key,
        "trace_seed": trace_seed, "estimator": est.name, "checkpoint": checkpoint,
        "seconds": n * (1.0 / trial.rate_hz), "ticks": n, "rate_hz": trial.rate_hz,
        "authenticated": live["authenticated"],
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
        "calibration": source, "safety": safety_summary(live, safety, same_safe),
    }
    summary["failures"] = failures(summary)
    summary["arrays"] = {"truth": truth, "estimate": live["estimates"], "offline": offline,
                         "offline_same_pattern": same, "received": live["received"],
                         "radius": live["radius"], "command": live["command"], "state": live["state"]}
    return summary


__all__ = ["DEFAULT_ESTIMATOR", "calibrate_live", "failures", "fit_estimator", "foreign_datagrams",
           "invariants", "loopback_session", "offline_safety", "pick_trial", "safety_summary"]
