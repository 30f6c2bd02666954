"""Where the open issues' must-reach targets stand, read off committed results (README block ``targets``).

Each target is checked against the result files the protocol-at-scale runs committed: the full profile on
Knot_Tying (``docs/results/full``, three training seeds per network) and the cross-task run, trained on
Knot_Tying and scored on Needle_Passing (``docs/results/cross-task``), plus the latency file the README
shows. A row gives the target as the issue states it, the measured value that decides it, and whether it is
met. Nothing here is typed from a run: change a result file and the table follows.
"""

from __future__ import annotations

import json
from pathlib import Path

from tipcast.benchmark.tables import fmt

CONDITIONS = ("c1", "c2", "c3", "c4", "c5", "c6", "b1", "b2", "b3")
#: issue 12's "today's default Informer" on Knot_Tying (ratio to the best classical estimator, as the issue
#: states it): the combination may be worse than this by at most 0.01 on any condition
ISSUE12_KT_INFORMER = dict(zip(CONDITIONS, (0.85, 0.85, 0.88, 0.92, 0.93, 0.97, 1.00, 0.97, 0.98),
                               strict=True))
#: the estimator rows the bound's targets name ("the default neural checkpoint" is the Informer)
BOUNDED = ("damped-velocity", "informer")
#: the latency file the table reads (the README's latest latency block), under ``docs/results``
LATENCY = "safety/latency_own_calibration_kt_s0.json"
#: the result files the table reads, under ``docs/results``
SOURCES = ("full/tables/safety_coverage.json", "full/tables/safety_governor.json",
           "full/tables/ratio_to_best_classical.json", "cross-task/tables/safety_coverage.json",
           "cross-task/tables/ratio_to_best_classical.json", LATENCY)


def _rows(path: Path) -> list[dict]:
    return json.loads(path.read_text())["rows"]


def _cells(path: Path) -> dict[tuple[str, str], dict]:
    return {(r["estimator"], r["condition"]): r for r in _rows(path)}


def _ratios(path: Path) -> dict[str, dict]:
    return {r["estimator"]: r for r in _rows(path)}


def _verdict(ok: bool, aim: bool = False) -> str:
    return "met" if ok else "not reached" if aim else "**missed**"


def _span(values: list[float], digits: int) -> str:
    return f"{fmt(min(values), digits)}–{fmt(max(values), digits)}"


def _bound_rows(task: str, cov: dict[tuple[str, str], dict], low: float, high: float | None,
                estimators: tuple[str, ...] = BOUNDED) -> list[list[str]]:
    band = f"{low:g}–{high:g} %" if high is not None else f"≥ {low:g} %"
    out = []
    for est in estimators:
        c = {k: cov[est, k]["coverage_lost_pct"] for k in CONDITIONS}
        worst = min(c, key=c.__getitem__)
        ok = min(c.values()) >= low and (high is None or max(c.values()) <= high)
        out.append(["11", f"{task}: coverage of the 95 % bound {band} on every condition, {est}",
                    f"{_span(list(c.values()), 2)} % (lowest: {worst})", _verdict(ok)])
    return out


def _sharpness_rows(cov: dict[tuple[str, str], dict]) -> list[list[str]]:
    out = []
    for est in BOUNDED:
        r = [cov[est, k]["radius_over_oracle"] for k in CONDITIONS]
        under = sum(x <= 1.0 for x in r)
        out.append(["11", f"Knot_Tying: radius / oracle ≤ 1.1 on every condition and ≤ 1.0 on ≥ 5, {est}",
                    f"{_span(r, 2)}; ≤ 1.0 on {under} of {len(r)}", _verdict(max(r) <= 1.1 and under >= 5)])
    return out


def _governor_rows(gov: dict[tuple[str, str], dict]) -> list[list[str]]:
    rows = list(gov.values())
    violations = int(sum(r["limit_violations"] for r in rows))
    worst = max(rows, key=lambda r: r["cmd_max_step_mm"] - r["truth_step_p999_mm"])
    step, truth = worst["cmd_max_step_mm"], worst["truth_step_p999_mm"]
    out = [["11", "Knot_Tying: governor limit violations = 0 (every bounded estimator and condition)",
            str(violations), _verdict(violations == 0)],
           ["11", "Knot_Tying: the command's largest step ≤ the truth's p99.9 step",
            f"{fmt(step, 2)} mm vs {fmt(truth, 2)} mm (closest: {worst['estimator']}, {worst['condition']})",
            _verdict(step <= truth)]]
    for est in BOUNDED:
        c = {k: gov[est, k]["cmd_over_raw"] for k in CONDITIONS[:6]}
        worst = max(c, key=c.__getitem__)
        out.append(["11", f"Knot_Tying: command / raw lost-step RMSE ≤ 1.05 on c1..c6, {est}",
                    f"{_span(list(c.values()), 3)} (highest: {worst})", _verdict(max(c.values()) <= 1.05)])
    return out


def _accuracy_rows(kt: dict[str, dict], np_: dict[str, dict]) -> list[list[str]]:
    comb_np, comb_kt = np_["combined"], kt["combined"]
    excess = {k: comb_kt[k] - ISSUE12_KT_INFORMER[k] for k in CONDITIONS}
    worst_kt = max(excess, key=excess.__getitem__)
    worst_np = max(CONDITIONS, key=lambda k: comb_np[k])
    short = {k: comb_np[k] for k in CONDITIONS[:3]}
    aim_short = {k: comb_kt[k] for k in ("c1", "c2")}
    aim_burst = {k: comb_kt[k] for k in ("b1", "b2", "b3")}
    return [
        ["12", "Needle_Passing (trained on Knot_Tying): `combined` ≤ 1.00 × the best classical everywhere",
         f"highest {fmt(comb_np[worst_np], 3)} ({worst_np})", _verdict(comb_np[worst_np] <= 1.0)],
        ["12", "Needle_Passing: `combined` ≤ 0.90 × on c1..c3", _span(list(short.values()), 3),
         _verdict(max(short.values()) <= 0.90)],
        ["12", "Knot_Tying: `combined` no more than 0.01 above the issue's Informer ratios on any condition",
         f"largest excess {fmt(excess[worst_kt], 3)} ({worst_kt})", _verdict(excess[worst_kt] <= 0.01)],
        ["12 (aim)", "Knot_Tying: `combined` ≤ 0.80 × on c1 and c2", _span(list(aim_short.values()), 3),
         _verdict(max(aim_short.values()) <= 0.80, aim=True)],
        ["12 (aim)", "Knot_Tying: `combined` ≤ 0.92 × on b1..b3", _span(list(aim_burst.values()), 3),
         _verdict(max(aim_burst.values()) <= 0.92, aim=True)],
    ]


def _latency_row(path: Path) -> list[str]:
    rows = json.loads(path.read_text())["rows"]
    p99 = max(r["estimate_latency"]["all"]["p99_us"] for r in rows)
    return ["11, 12", "per-tick p99 ≤ 0.5 ms on one thread (estimate, radius, governor; every candidate)",
            f"highest p99 {fmt(p99, 0)} µs over {len(rows)} estimator × backend × path rows",
            _verdict(p99 <= 500)]


def target_rows(results: Path) -> list[list[str]]:
    """[issue, target, measured, verdict] rows from the files ``SOURCES`` under ``results``."""
    f = {rel: results / rel for rel in SOURCES}
    cov_kt = _cells(f["full/tables/safety_coverage.json"])
    rows = _bound_rows("Knot_Tying", cov_kt, 94, 96)
    rows += _sharpness_rows(cov_kt)
    # the cross-task run calibrates every bound on Knot_Tying's user C, so only the checkpoint's row is the
    # issue's Needle_Passing target (damped velocity fitted and calibrated on Needle_Passing is not in it)
    rows += _bound_rows("Needle_Passing (the Knot_Tying checkpoints, online update on)",
                        _cells(f["cross-task/tables/safety_coverage.json"]), 93, None, ("informer",))
    rows += _governor_rows(_cells(f["full/tables/safety_governor.json"]))
    rows += _accuracy_rows(_ratios(f["full/tables/ratio_to_best_classical.json"]),
                           _ratios(f["cross-task/tables/ratio_to_best_classical.json"]))
    rows.append(_latency_row(f[LATENCY]))
    return rows
