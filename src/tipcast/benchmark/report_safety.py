"""The report's safe-output tables (issue 11): the error bound's coverage and the governor's command stream.

Every number is a cell's ``safety`` block (``grid.run_cell``: ``evaluate --intervals 0.95 --governor`` on
the same streams and estimates as the cell's other metrics). Shown for the rows that matter to whoever
drives a robot with tipcast: the live path's default estimator (damped velocity), the proposed model and
the best baseline; the other estimators' blocks are in the cells (and the tables' JSON / CSV). A neural
row is the mean over its seeds (and folds) of the per-cell values; coverage by frames since the last packet
is pooled over the conditions exactly (weighted by each bin's scored pairs) before that mean.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from tipcast.benchmark.grid import BASE, R_MAX_SWEEP_MM
from tipcast.benchmark.profiles import COMBINED, LIVE_SAFETY, PROPOSED
from tipcast.benchmark.results import Results, Row
from tipcast.benchmark.tables import Table, fmt, mean_std
from tipcast.protocol.metrics import GAP_BINS

#: the live path's default estimator (``tipcast demo``'s, ``runtime.session.DEFAULT_ESTIMATOR``)
DEFAULT_ESTIMATOR = "damped-velocity"


def safety_rows(res: Results) -> list[Row]:
    """The rows the safety tables show: damped velocity, the proposed model, its combination (the live
    path's default with a checkpoint), the best baseline."""
    want = [DEFAULT_ESTIMATOR, PROPOSED, COMBINED]
    base = res.best_baseline()
    if base is not None:
        want.append(base.estimator)
    rows = [r for name in dict.fromkeys(want) for r in res.rows if r.estimator == name]
    return [r for r in rows if any(res.safety(r, s, res.p.conditions) for s in res.seeds(r))]


def _per_seed(res: Results, row: Row, conditions: Sequence[str], f: Callable[[list[dict]], float]
              ) -> tuple[float, int]:
    """Mean over seeds of ``f`` (the seed's safety blocks over ``conditions``, every fold)."""
    vals = [f(blocks) for s in res.seeds(row) if (blocks := res.safety(row, s, conditions))]
    return mean_std(vals)[0], len(vals)


def _mean(key: str, scale: float = 1.0, sub: str = "metrics") -> Callable[[list[dict]], float]:
    def f(blocks: list[dict]) -> float:
        return float(np.mean([scale * b[sub][key] for b in blocks]))
    return f


def _ratio(blocks: list[dict]) -> float:
    return float(np.mean([b["metrics"]["radius_mean_mm"] / b["metrics"]["oracle_radius_mm"] for b in blocks]))


def table_coverage(res: Results) -> Table:
    t = Table(
        "safety_coverage",
        "Error bound (95 %) per condition: coverage of the lost steps (both arms), mean radius, the oracle's "
        "radius (the exact 95 % quantile of the test errors per band of frames since the last packet) and "
        "their ratio",
        ["estimator", "condition", "seeds", "coverage %", "radius mm", "oracle mm", "radius / oracle"],
    )
    for row in safety_rows(res):
        for c in res.p.conditions:
            cov, n = _per_seed(res, row, [c], _mean("coverage_lost", 100.0))
            if not n:
                continue
            rad = _per_seed(res, row, [c], _mean("radius_mean_mm"))[0]
            orc = _per_seed(res, row, [c], _mean("oracle_radius_mm"))[0]
            ratio = _per_seed(res, row, [c], _ratio)[0]
            t.rows.append([row.label, c, str(n) if row.neural else "—", fmt(cov, 1), fmt(rad, 2), fmt(orc, 2),
                           fmt(ratio, 3)])
            t.raw.append({"estimator": row.label, "condition": c, "seeds": n, "coverage_lost_pct": cov,
                          "radius_mean_mm": rad, "oracle_radius_mm": orc, "radius_over_oracle": ratio})
    return t


def _gap_coverage(label: str) -> Callable[[list[dict]], float]:
    def f(blocks: list[dict]) -> float:
        bins = [b["metrics"]["coverage_by_gap"].get(label) for b in blocks]
        bins = [x for x in bins if x is not None and x["pairs"] > 0]
        n = sum(x["pairs"] for x in bins)
        return 100.0 * sum(x["coverage"] * x["pairs"] for x in bins) / n if n else float("nan")
    return f


def table_coverage_by_gap(res: Results) -> Table:
    labels = [b[0] for b in GAP_BINS]
    t = Table(
        "safety_coverage_by_gap",
        "Coverage (%) of the 95 % bound by frames since the last received packet, pooled over every "
        f"condition ({', '.join(res.p.conditions)})",
        ["estimator", *labels],
    )
    for row in safety_rows(res):
        vals = {b: _per_seed(res, row, res.p.conditions, _gap_coverage(b))[0] for b in labels}
        t.rows.append([row.label, *[fmt(vals[b], 1) for b in labels]])
        t.raw.append({"estimator": row.label, **vals})
    return t


#: (metrics key, header, scale, digits) of the governor table
GOVERNOR_COLUMNS = (
    ("cmd_rmse_lost_mm", "cmd RMSE lost mm", 1.0, 3),
    ("raw_rmse_lost_mm", "estimate RMSE lost mm", 1.0, 3),
    ("cmd_max_step_mm", "cmd max step mm", 1.0, 2),
    ("truth_step_p999_mm", "truth step p99.9 mm", 1.0, 2),
    ("held_fraction", "held % of lost", 100.0, 1),
    ("lost_over_5mm", "cmd lost > 5 mm %", 100.0, 1),
)


def _violations(blocks: list[dict]) -> float:
    return float(sum(b["metrics"]["limit_violations"] for b in blocks))


def table_governor(res: Results) -> Table:
    heads = [h for _, h, _, _ in GOVERNOR_COLUMNS]
    t = Table(
        "safety_governor",
        "Governor per condition (r_max = 25 mm): the command stream sent to the robot against the raw "
        "estimate, its largest step against the surgeons' own p99.9 step, limit violations and time held",
        ["estimator", "condition", *heads[:2], "cmd / estimate", *heads[2:4], "violations", *heads[4:]],
    )
    for row in safety_rows(res):
        for c in res.p.conditions:
            viol, n = _per_seed(res, row, [c], _violations)
            if not n:
                continue
            vals = {k: _per_seed(res, row, [c], _mean(k, scale))[0] for k, _, scale, _ in GOVERNOR_COLUMNS}
            raw = vals["raw_rmse_lost_mm"]
            ratio = vals["cmd_rmse_lost_mm"] / raw if raw else math.nan
            cells = [fmt(vals[k], d) for k, _, _, d in GOVERNOR_COLUMNS]
            t.rows.append([row.label, c, *cells[:2], fmt(ratio, 3), *cells[2:4], fmt(viol, 0), *cells[4:]])
            t.raw.append({"estimator": row.label, "condition": c, **vals, "cmd_over_raw": ratio,
                          "limit_violations": viol})
    return t


#: (governor metrics key, scale, digits) of the r_max table
R_MAX_COLUMNS = (("held_fraction", 100.0, 1), ("cmd_rmse_lost_mm", 1.0, 3), ("cmd_rmse_all_mm", 1.0, 3),
                 ("lost_over_5mm", 100.0, 1))


def _swept(r_mm: float, key: str, scale: float) -> Callable[[list[dict]], float]:
    """Mean over the blocks of one r_max's governor metric (``grid.run_cell``'s ``r_max_sweep``)."""
    def f(blocks: list[dict]) -> float:
        v = [scale * b["r_max_sweep"][str(float(r_mm))][key] for b in blocks if "r_max_sweep" in b]
        return float(np.mean(v)) if v else float("nan")
    return f


def table_r_max(res: Results) -> Table:
    cond = res.p.figure_condition
    t = Table(
        "safety_r_max",
        f"The governor's hold threshold r_max under {cond}: time held against the command's error "
        "(the same estimates and radii; the governor alone changes)",
        ["estimator", "r_max mm", "held % of lost", "cmd RMSE lost mm", "cmd RMSE all mm",
         "cmd lost > 5 mm %"],
    )
    for row in safety_rows(res):
        for r_mm in R_MAX_SWEEP_MM:
            vals = {k: _per_seed(res, row, [cond], _swept(r_mm, k, s))[0] for k, s, _ in R_MAX_COLUMNS}
            if all(math.isnan(v) for v in vals.values()):
                continue
            label = "∞" if math.isinf(r_mm) else fmt(r_mm, 0)
            t.rows.append([row.label, label, *[fmt(vals[k], d) for k, _, d in R_MAX_COLUMNS]])
            t.raw.append({"estimator": row.label, "r_max_mm": None if math.isinf(r_mm) else r_mm, **vals})
    return t


def table_every_estimator(res: Results) -> Table | None:
    """Every estimator whose cells carry a bound (the ``full`` profile scores all of them): coverage per
    condition, the worst radius / oracle and the governor's limit violations over all conditions. None
    when only the live three (``profiles.LIVE_SAFETY``) have one (the small profiles)."""
    rows = [r for r in res.rows if r.variant == BASE
            and any(res.safety(r, s, res.p.conditions) for s in res.seeds(r))]
    if all(r.estimator in LIVE_SAFETY for r in rows):
        return None
    conds = list(res.p.conditions)
    t = Table(
        "safety_every_estimator",
        "Every estimator's 95 % bound (calibrated on its own errors on the validation user): coverage (%) of "
        "the lost steps per condition, the largest radius / oracle over the conditions, and the governor's "
        "limit violations summed over every condition and seed",
        ["estimator", *conds, "max radius / oracle", "violations"],
    )
    for row in rows:
        cov = {c: _per_seed(res, row, [c], _mean("coverage_lost", 100.0))[0] for c in conds}
        worst = max(_per_seed(res, row, [c], _ratio)[0] for c in conds)
        viol = sum(mean * n for mean, n in (_per_seed(res, row, [c], _violations) for c in conds))
        t.rows.append([row.label, *[fmt(cov[c], 1) for c in conds], fmt(worst, 3), fmt(viol, 0)])
        t.raw.append({"estimator": row.label, **{f"coverage_{c}_pct": cov[c] for c in conds},
                      "max_radius_over_oracle": worst, "limit_violations": viol})
    return t


def table_safety_by_fold(res: Results) -> Table | None:
    """Leave one user out: per test user, the bound's coverage per condition, the governor's largest
    step against that user's own p99.9 step, and its violations (mean over seeds; max and sum over the
    conditions). Each fold is calibrated on its own validation user and limited by its own training
    users, so the pooled table hides which surgeon a bound or a step limit fits worst; this shows it.
    ``None`` with one fold."""
    folds = sorted({k.fold for k in res.planned})
    if len(folds) < 2:
        return None
    conds = list(res.p.conditions)
    t = Table(
        "safety_by_fold",
        "Per test user (leave one user out): coverage (%) of the 95 % bound per condition; the governor's "
        "largest command step over the conditions against the test user's own p99.9 step, and its limit "
        "violations",
        ["test user", "estimator", *conds, "cmd max step mm", "truth step p99.9 mm", "violations"],
    )
    for fold in folds:
        user = fold.removeprefix("louo-")
        for row in safety_rows(res):
            want = (row.estimator, row.variant, fold)
            mine = [(k.condition, cell["safety"]["metrics"]) for k, cell in res.cells.items()
                    if (k.estimator, k.variant, k.fold) == want and "safety" in cell]
            blocks = {c: [m for cond, m in mine if cond == c] for c in conds}
            if not any(blocks.values()):
                continue
            cov = {c: 100.0 * float(np.mean([m["coverage_lost"] for m in b])) if b else math.nan
                   for c, b in blocks.items()}
            every = [m for b in blocks.values() for m in b]
            step = max(m["cmd_max_step_mm"] for m in every)
            truth = float(np.mean([m["truth_step_p999_mm"] for m in every]))
            viol = float(sum(m["limit_violations"] for m in every))
            t.rows.append([user, row.label, *[fmt(cov[c], 1) for c in conds], fmt(step, 2), fmt(truth, 2),
                           fmt(viol, 0)])
            t.raw.append({"test user": user, "estimator": row.label,
                          **{f"coverage_{c}_pct": cov[c] for c in conds}, "cmd_max_step_mm": step,
                          "truth_step_p999_mm": truth, "limit_violations": viol})
    return t


def safety_tables(res: Results) -> list[Table]:
    """The safe-output tables of a report, in the order it shows them."""
    optional = [table_every_estimator(res), table_safety_by_fold(res)]
    return [table_coverage(res), table_coverage_by_gap(res), table_governor(res), table_r_max(res),
            *[t for t in optional if t is not None]]
