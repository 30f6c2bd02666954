"""Calibrated error bounds and the safety governor on JIGSAWS, for damped velocity (issue 11).

Knot_Tying: damped velocity fitted as ``tipcast evaluate`` fits it (``fit_streams``: training users,
c1..c6, seed 0); governor limits from the training users (p99.9 step/speed/acceleration, box ± 1 cm);
bound calibrated on validation user C only (all nine conditions, trace seeds 100..104); scored on test
users E, I with the protocol's K = 5 traces (seeds 0..4), estimator → bound → governor stepped tick by tick.
Needle_Passing: the same, fitted and calibrated on that task's own users (bound only, no governor).
Also: per-tick latency of estimate + radius + governor on one thread, and the r_max trade-off on b2.

First every free choice of the bound and the governor is made on validation user C (selection tables);
then E, I are scored once. Usage: ``python benchmarks/safety_bounds.py [JIGSAWS_ROOT] [OUT_JSON]
[--select-only | --config EARLIER_JSON]`` (``--config``: take the choices of an earlier run's JSON).
"""

from __future__ import annotations

import sys
import time

import numpy as np
import torch

from tipcast.estimators import make_estimator
from tipcast.io import write_json
from tipcast.kinematics import load_task, split_by_user
from tipcast.network import CONDITIONS
from tipcast.network.stream import frames_since_received
from tipcast.protocol.metrics import GAP_BINS
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import ConformalBound, k_bin
from tipcast.safety.conformal import calibrate, calibration_scores, fit_quantiles
from tipcast.safety.evaluate import SafetyTrace, governor_metrics, interval_metrics, run_safety
from tipcast.safety.governor import Governor, Limits
from tipcast.safety.offline import bound_stream
from tipcast.safety.shadow import arm_norms

torch.set_num_threads(1)
_args = [a for i, a in enumerate(sys.argv[1:]) if not a.startswith("--") and sys.argv[i] != "--config"]
root = _args[0] if _args else "../shared/data/jigsaws"
out_path = _args[1] if len(_args) > 1 else None
CAL_SEEDS, TEST_SEEDS = range(100, 105), range(5)


def seed_major(trials, cond, seeds):
    """The test streams in the order a receiver running on would meet them: all trials of trace 0, then 1 ...
    (the online update carries θ from stream to stream, so the same trial is never met twice in a row)."""
    return [s for seed in seeds for s in make_streams(trials, cond, [seed])]


def fresh(bound: ConformalBound) -> ConformalBound:
    """The calibrated bound with the online update restarted (θ = 0): once per condition."""
    return ConformalBound.from_dict(bound.to_dict())
results: dict = {}


# -- honest selection: every free choice of the bound on validation user C only -------------------------
SEL_CAL, SEL_SEEDS = range(100, 103), range(103, 105)  # calibrate on C's traces 100-102, select on 103-104
BETAS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
LAMS = (0.05, 0.1, 0.2, 0.35)
# (γ, carry, H_fb); a small grid because every setting is a tick-by-tick run over 2 × 90 streams
ONLINE = [(0.0, True, 60), (0.01, True, 60), (0.02, True, 60), (0.01, False, 60)]


def _oracle(k, err, alpha=0.05):
    """Per pair, the exact 1 − α quantile of its own k-bin's errors (the oracle of PROTOCOL.md)."""
    bins, out = k_bin(k), np.empty_like(err)
    for b in np.unique(bins):
        out[bins == b] = np.quantile(err[bins == b], 1 - alpha, method="inverted_cdf")
    return out


def select_score(split, dv):
    """The difficulty score σ^β: EWMA weight λ of the 1-step shadow error, and β per k-bin. For each λ the
    calibration scores of C's traces 100-102 and the test pairs of C's traces 103-104 are computed once;
    for each β the static bound is fitted on the former and measured on the latter (nine conditions
    pooled). Per bin, the β of the narrowest mean radius among those covering ≥ 94 % there; then the λ
    whose per-bin choice gives the smallest mean over bins of radius / oracle (the bin's exact 95 %
    quantile of C's own errors): the issue's sharpness measure, without letting the long bins of the
    bursts (radii of centimetres) outweigh the short ones."""
    cal = [s for c in CONDITIONS for s in make_streams(split.val, c, SEL_CAL)]
    sel = [s for c in CONDITIONS for s in make_streams(split.val, c, SEL_SEEDS)]
    print("\n### Selection 1 (user C only): the difficulty score — static bound calibrated on C's traces "
          "100-102, mean radius mm on C's traces 103-104 (nine conditions pooled; coverage %)\n")
    print("| λ | " + " | ".join(f"β = {b}" for b in BETAS) + " | β per bin (chosen) | its radius / oracle, "
          "mean over bins (coverage) |\n|"
          + "---|" * (len(BETAS) + 3))
    table, best = {}, None
    for lam in LAMS:
        probe = ConformalBound(dv.gain_, dv.tau_, feedback="reference", lam=lam, gamma=0.0)
        cal_scores = calibration_scores(probe, cal, dv)
        k, err, sig, _ = calibration_scores(probe, sel, dv)
        bins, arm = k_bin(k), np.tile([0, 1], len(k) // 2)
        radii, covs = [], []
        for beta in BETAS:
            bd = fit_quantiles(ConformalBound(dv.gain_, dv.tau_, feedback="reference", lam=lam, power=beta,
                                              gamma=0.0), *cal_scores)
            r = bd.quantiles[bins] * np.where(np.isnan(sig), bd.sigma_default[arm], sig) ** beta
            radii.append(r)
            covs.append(err <= r)
        radii, covs = np.array(radii), np.array(covs)
        choice = np.full(len(GAP_BINS), 0.4)
        pick = np.zeros(len(k), int)
        for j in range(len(GAP_BINS)):
            m = bins == j
            if not m.any():
                continue
            mean_r, cov = radii[:, m].mean(axis=1), covs[:, m].mean(axis=1)
            ok = cov >= 0.94
            i = int(np.argmin(np.where(ok, mean_r, np.inf))) if ok.any() else int(np.argmax(cov))
            choice[j], pick[m] = BETAS[i], i
        r_best = radii[pick, np.arange(len(k))]
        oracle = _oracle(k, err)
        total = float(np.mean([r_best[bins == j].mean() / oracle[bins == j][0] for j in np.unique(bins)]))
        table[str(lam)] = {"radius_mm": (1e3 * radii.mean(axis=1)).tolist(),
                           "coverage": covs.mean(axis=1).tolist(), "per_bin_beta": choice.tolist(),
                           "per_bin_radius_over_oracle": total,
                           "per_bin_coverage": float((err <= r_best).mean())}
        print(f"| {lam} | " + " | ".join(f"{1e3 * r.mean():.3f} ({100 * c.mean():.1f})"
                                         for r, c in zip(radii, covs, strict=True))
              + f" | {', '.join(str(x) for x in choice)} | {total:.3f} ({100 * (err <= r_best).mean():.1f})"
              " |",
              flush=True)
        if best is None or total < best[0]:
            best = (total, lam, choice)
    _, lam, choice = best
    print(f"\nchosen: λ = {lam}, β per bin = {choice.tolist()}", flush=True)
    results["selection_score"] = {"table": table, "chosen": {"lam": lam, "power": choice.tolist()}}
    return {"lam": lam, "power": choice.tolist()}


def _online_rows(split, dv, bound, users, seeds):
    """Per condition, the online bound run seed-major (θ carried stream to stream, fresh per condition):
    coverage and radius / oracle."""
    rows = {}
    for cond in CONDITIONS:
        streams = seed_major(users, cond, seeds)
        b, trs = fresh(bound), []
        for s in streams:
            e = dv.estimate(s)
            trs.append(SafetyTrace(e, bound_stream(b, s, e), e, np.zeros((len(s), 2))))
        m = interval_metrics([s.truth for s in streams], trs, [s.received for s in streams])
        rows[cond] = (m["coverage_lost"], m["radius_mean_mm"] / m["oracle_radius_mm"])
    return rows


def online_row(gamma, carry, H, kt, npc) -> str:
    ckt, cnp = np.array([v[0] for v in kt.values()]), np.array([v[0] for v in npc.values()])
    rkt, rnp = np.mean([v[1] for v in kt.values()]), np.mean([v[1] for v in npc.values()])
    return (f"| {gamma} | {carry} | {H} | {100 * ckt.min():.1f}–{100 * ckt.max():.1f} | {rkt:.3f} | "
            f"{100 * cnp.min():.1f}–{100 * cnp.max():.1f} | {rnp:.3f} | {100 * band_miss(kt, npc):.1f} |")


def band_miss(kt: dict, npc: dict) -> float:
    """How far a setting's coverage falls outside the bands: 94-96 % on every KT user C condition, and
    93-96 % on every Needle_Passing user C one (≥ 93 % is the issue's target there; above 96 % the bound
    is wider than it need be — an update that does not adapt over-covers on the other task)."""
    ckt, cnp = np.array([v[0] for v in kt.values()]), np.array([v[0] for v in npc.values()])
    return float(max(0.0, 0.94 - ckt.min(), ckt.max() - 0.96, 0.93 - cnp.min(), cnp.max() - 0.96))


def online_choice(table: dict) -> tuple:
    """The narrowest mean radius/oracle on KT C among the settings inside the bands, else the smallest
    band miss (``table``: setting "γ/carry/H" → per-condition (coverage, ratio) on KT C and NP C)."""
    scored = []
    for key, rows in table.items():
        g, carry, H = key.split("/")
        miss = band_miss(rows["kt_c"], rows["np_c"])
        ratio = float(np.mean([v[1] for v in rows["kt_c"].values()]))
        scored.append((miss > 0, miss if miss > 0 else ratio, (float(g), carry == "True", int(H))))
    return min(scored)[2]


def select_online(split, dv, score, np_val):
    """γ and carry of the online update (H_fb = 60): calibrated on KT user C's traces 100-102, scored on
    KT C's traces 103-104 (same user: the update must not hurt) and on Needle_Passing's user C, traces
    103-104 (another task: the update must restore coverage); chosen by ``online_choice``."""
    cal = [s for c in CONDITIONS for s in make_streams(split.val, c, SEL_CAL)]
    print("\n### Selection 2 (user C only): the online update — coverage % on every condition "
          "(min–max), mean radius/oracle\n")
    print("| γ | carry | H_fb | KT user C (103-104) cov | ratio | NP user C (103-104) cov | ratio | "
          "band miss |\n|---|---|---|---|---|---|---|---|")
    table = {}
    for gamma, carry, H in ONLINE:
        bound = calibrate(ConformalBound(dv.gain_, dv.tau_, feedback="reference", gamma=gamma, carry=carry,
                                         feedback_horizon=H, **score), cal, dv)
        kt = _online_rows(split, dv, bound, split.val, SEL_SEEDS)
        npc = _online_rows(split, dv, bound, np_val, SEL_SEEDS)
        table[f"{gamma}/{carry}/{H}"] = {"kt_c": kt, "np_c": npc}
        print(online_row(gamma, carry, H, kt, npc), flush=True)
    gamma, carry, H = online_choice(table)
    print(f"| **chosen** | {carry} | {H} | γ = {gamma} | | | | |", flush=True)
    results["selection_online"] = {"table": table, "chosen": {"gamma": gamma, "carry": carry,
                                                              "feedback_horizon": H}}
    return {**score, "gamma": gamma, "carry": carry, "feedback_horizon": H}


def setup(task: str, config: dict | None = None):
    """Fit damped velocity on the task's training users and calibrate the bound (``config``: the choices
    made on user C) on the task's user C, all five traces 100-104 (re-calibrated on all of C once chosen)."""
    split = split_by_user(load_task(root, task))
    dv = make_estimator("damped-velocity").fit(fit_streams(split.train))
    cal = [s for c in CONDITIONS for s in make_streams(split.val, c, CAL_SEEDS)]
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_, feedback="reference", **(config or {})), cal, dv)
    return split, dv, bound


def static_coverage(dv, bound, streams) -> dict:
    static = ConformalBound.from_dict({**bound.to_dict(), "gamma": 0.0})
    trs = []
    for s in streams:
        e = dv.estimate(s)
        trs.append(SafetyTrace(e, bound_stream(static, s, e), e, np.zeros((len(s), 2))))
    return interval_metrics([s.truth for s in streams], trs, [s.received for s in streams])


def knot_tying(config: dict) -> None:
    split, dv, bound = setup("Knot_Tying", config)
    accel_q = accel_selection(split, dv, bound)
    limits = Limits.from_trials(split.train, accel_q=accel_q)
    results["knot_tying"] = {"fitted": dv.fitted_params(), "bound": bound.to_dict(),
                             "limits": limits.to_dict(), "rows": {}}
    print(f"## Knot_Tying, damped velocity {dv.fitted_params()}, calibrated on user C (seeds 100-104)\n")
    print("| cond | coverage (static) | coverage | radius mm | oracle mm | radius/oracle | raw lost RMSE | "
          "cmd lost RMSE | cmd/raw | cmd all RMSE | cmd max step | truth step p99.9 | violations | held | "
          "raw >5mm | cmd >5mm | excess from truth > ε_sync (≤ 10 ticks before) |")
    print("|" + "---|" * 17)
    for cond in CONDITIONS:
        streams = seed_major(split.test, cond, TEST_SEEDS)
        b = fresh(bound)
        traces = [run_safety(s, dv, b, Governor(limits)) for s in streams]
        truths, recs = [s.truth for s in streams], [s.received for s in streams]
        m = interval_metrics(truths, traces, recs)
        g = governor_metrics(truths, traces, recs, limits)
        st = static_coverage(dv, bound, streams)
        g.update(excess_sources(streams, traces, limits))
        results["knot_tying"]["rows"][cond] = {**m, **g, "coverage_lost_static": st["coverage_lost"],
                                               "radius_mean_mm_static": st["radius_mean_mm"]}
        print(f"| {cond} | {100 * st['coverage_lost']:.1f} % | {100 * m['coverage_lost']:.1f} % | "
              f"{m['radius_mean_mm']:.2f} | {m['oracle_radius_mm']:.2f} | "
              f"{m['radius_mean_mm'] / m['oracle_radius_mm']:.3f} | {g['raw_rmse_lost_mm']:.3f} | "
              f"{g['cmd_rmse_lost_mm']:.3f} | {g['cmd_rmse_lost_mm'] / g['raw_rmse_lost_mm']:.3f} | "
              f"{g['cmd_rmse_all_mm']:.3f} | {g['cmd_max_step_mm']:.2f} | {g['truth_step_p999_mm']:.2f} | "
              f"{g['limit_violations']} | {100 * g['held_fraction']:.1f} % | "
              f"{100 * g['raw_lost_over_5mm']:.1f} % | {100 * g['lost_over_5mm']:.1f} % | "
              f"{100 * g['excess_share_truth_outran_step']:.0f} % |", flush=True)
    latency(split, dv, fresh(bound), limits)
    r_max_tradeoff(split, dv, bound, limits)


def accel_selection(split, dv, bound) -> float:
    """Selection 3 (user C only): the training quantile of a_max. The step limit stays the training users'
    p99.9 (the study's ε_sync); the acceleration is a second difference of 30 Hz positions, so the
    surgeons' own p99.9 is broken by their own motion once in a thousand ticks and every such tick makes
    the command lag for several more. Scored on C's traces 100-101 (c1, c3, c6); the smallest mean
    cmd / raw lost-step RMSE is kept."""
    print("\n### Selection 3 (user C only): the a_max quantile — cmd / raw lost-step RMSE, "
          "C's traces 100-101\n")
    print("| a_max quantile of the training users | c1 | c3 | c6 | mean |\n|---|---|---|---|---|")
    results["accel_selection"], best = {}, None
    for q in (0.999, 0.9999, 1.0):
        limits = Limits.from_trials(split.train, accel_q=q)
        ratios = []
        for cond in ("c1", "c3", "c6"):
            streams = seed_major(split.val, cond, SEL_CAL[:2])
            b = fresh(bound)
            traces = [run_safety(s, dv, b, Governor(limits)) for s in streams]
            g = governor_metrics([s.truth for s in streams], traces, [s.received for s in streams], limits)
            results["accel_selection"][f"{q}/{cond}"] = g
            ratios.append(g["cmd_rmse_lost_mm"] / g["raw_rmse_lost_mm"])
        print(f"| {q} ({limits.accel[0]:.2f}, {limits.accel[1]:.2f} m/s²) | "
              + " | ".join(f"{r:.3f}" for r in ratios) + f" | {np.mean(ratios):.3f} |", flush=True)
        if best is None or np.mean(ratios) < best[0]:
            best = (float(np.mean(ratios)), q)
    print(f"\nchosen: a_max = the training users' {best[1]} quantile\n", flush=True)
    return best[1]


def excess_sources(streams, traces, limits, window: int = 10) -> dict:
    """Where the command's extra lost-step error comes from: the share of Σ(‖c − p‖² − ‖p̂ − p‖²) over
    the lost (tick, arm) pairs whose truth outran the step limit ε_sync within the last ``window`` ticks
    (the command cannot follow the surgeon there, by construction), and of the rest (rejoin lag)."""
    ex, outran = [], []
    for s, tr in zip(streams, traces, strict=True):
        lost = frames_since_received(s.received) >= 1
        e = arm_norms(tr.command - s.truth) ** 2 - arm_norms(tr.estimate - s.truth) ** 2
        over = np.zeros((len(s), 2), bool)
        over[1:] = arm_norms(np.diff(s.truth, axis=0)) > limits.step
        # any over-limit truth step in the last ``window`` ticks (a running count)
        c = np.cumsum(np.vstack([np.zeros((1, 2), int), over.astype(int)]), axis=0)
        idx = np.arange(len(s))
        recent = (c[idx + 1] - c[np.maximum(idx + 1 - window, 0)]) > 0
        ex.append(e[lost].ravel())
        outran.append(recent[lost].ravel())
    e, o = np.concatenate(ex), np.concatenate(outran)
    tot = e.sum()
    return {"excess_share_truth_outran_step": float(e[o].sum() / tot) if tot > 0 else float("nan"),
            "excess_share_rest": float(e[~o].sum() / tot) if tot > 0 else float("nan")}


def latency(split, dv, bound, limits) -> None:
    """Per tick: estimator step + bound step + governor step on one thread (c6, one trace): wall time, and
    the thread's CPU time (on a shared machine the wall p99 is the scheduler's preemptions, not this code)."""
    s = make_streams(split.test[:2], "c6", [0])
    gov = Governor(limits)
    wall, cpu = [], []
    for stream in s:
        dv.reset()
        bound.reset()
        gov.reset()
        frames, rec = stream.trial.frames, stream.received
        for t in range(len(stream)):
            frame = frames[t] if rec[t] else None
            t0, c0 = time.perf_counter(), time.thread_time()
            e = dv.step(frame)
            r = bound.step(frame, e)
            gov.step(e, r, frame is not None)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
    results["latency_us"] = {}
    for name, xs in (("wall", wall), ("thread_cpu", cpu)):
        us = 1e6 * np.array(xs)
        p50, p99 = np.percentile(us, [50, 99])
        results["latency_us"][name] = {"p50": float(p50), "p99": float(p99), "max": float(us.max()),
                                       "ticks": len(us)}
        print(f"\nlatency per tick (estimate + radius + governor, 1 thread, c6, {name}): "
              f"p50 {p50:.0f} us, p99 {p99:.0f} us, max {us.max():.0f} us over {len(us)} ticks")


def r_max_tradeoff(split, dv, bound, limits) -> None:
    streams = seed_major(split.test, "b2", TEST_SEEDS[:2])
    truths, recs = [s.truth for s in streams], [s.received for s in streams]
    print("\n| r_max (b2, seeds 0-1) | held | cmd lost RMSE | cmd all RMSE | cmd >5mm |\n"
          "|---|---|---|---|---|")
    results["r_max_b2"] = {}
    for r_max in (0.005, 0.01, 0.025, 0.05, np.inf):
        b = fresh(bound)
        traces = [run_safety(s, dv, b, Governor(limits, r_max=r_max)) for s in streams]
        g = governor_metrics(truths, traces, recs, limits)
        results["r_max_b2"][str(r_max)] = g
        print(f"| {1e3 * r_max:.0f} mm | {100 * g['held_fraction']:.1f} % | {g['cmd_rmse_lost_mm']:.3f} | "
              f"{g['cmd_rmse_all_mm']:.3f} | {100 * g['lost_over_5mm']:.1f} % |", flush=True)


def needle_passing(config: dict) -> None:
    split, dv, bound = setup("Needle_Passing", config)
    results["needle_passing"] = {"fitted": dv.fitted_params(), "bound": bound.to_dict(), "rows": {}}
    print(f"\n## Needle_Passing, damped velocity {dv.fitted_params()}, calibrated on its user C\n")
    print("| cond | coverage (static) | coverage (adaptive) | radius mm | oracle mm | radius/oracle |\n"
          "|---|---|---|---|---|---|")
    for cond in CONDITIONS:
        streams = seed_major(split.test, cond, TEST_SEEDS)
        trs, b = [], fresh(bound)
        for s in streams:
            e = dv.estimate(s)
            trs.append(SafetyTrace(e, bound_stream(b, s, e), e, np.zeros((len(s), 2))))
        m = interval_metrics([s.truth for s in streams], trs, [s.received for s in streams])
        st = static_coverage(dv, bound, streams)
        results["needle_passing"]["rows"][cond] = {**m, "coverage_lost_static": st["coverage_lost"]}
        print(f"| {cond} | {100 * st['coverage_lost']:.1f} % | {100 * m['coverage_lost']:.1f} % | "
              f"{m['radius_mean_mm']:.2f} | {m['oracle_radius_mm']:.2f} | "
              f"{m['radius_mean_mm'] / m['oracle_radius_mm']:.3f} |", flush=True)


def select() -> dict:
    """Every free choice of the bound, made on validation user C only (before E, I are looked at)."""
    split = split_by_user(load_task(root, "Knot_Tying"))
    dv = make_estimator("damped-velocity").fit(fit_streams(split.train))
    np_val = split_by_user(load_task(root, "Needle_Passing")).val
    return select_online(split, dv, select_score(split, dv), np_val)


if __name__ == "__main__":
    if "--config" in sys.argv:  # the choices of an earlier run's selection (its JSON), not made again
        import json
        from pathlib import Path

        earlier = json.loads(Path(sys.argv[sys.argv.index("--config") + 1]).read_text())
        results.update({k: v for k, v in earlier.items() if k.startswith("selection")})
        table = earlier["selection_online"]["table"]
        print("### Selection 2 (user C only), from the earlier run: the online update\n")
        print("| γ | carry | H_fb | KT user C (103-104) cov | ratio | NP user C (103-104) cov | ratio | "
              "band miss |\n|---|---|---|---|---|---|---|---|")
        for key, rows in table.items():
            g, c, h = key.split("/")
            print(online_row(g, c, h, rows["kt_c"], rows["np_c"]))
        gamma, carry, H = online_choice(table)  # re-chosen with this file's rule
        chosen = {**earlier["selection_score"]["chosen"], "gamma": gamma, "carry": carry,
                  "feedback_horizon": H}
    else:
        chosen = select()
    results["chosen"] = chosen
    print(f"\nchosen on user C: {chosen}; now E, I scored once\n")
    if "--select-only" not in sys.argv:
        knot_tying(chosen)
        needle_passing(chosen)
    if out_path:
        write_json(results, out_path)
