"""The report's tables, computed from the finished cells: what numbers the report shows (not how it reads).

Each ``table_*`` function turns ``Results`` into one ``Table`` (formatted rows for Markdown, raw values for
CSV/JSON); ``compute_tables`` makes every table of a report. Rendering them into ``report.md`` is
``tipcast.benchmark.report``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tipcast.benchmark.grid import BASE
from tipcast.benchmark.profiles import COMBINED, PROPOSED
from tipcast.benchmark.report_safety import safety_tables
from tipcast.benchmark.results import Results, condition_sets
from tipcast.benchmark.tables import Table, fmt, fmt_pm, mean_std, pool
from tipcast.kinematics.schema import TARGET_NAMES
from tipcast.protocol.metrics import GAP_BINS

AXIS_LABELS = ("L x", "L y", "L z", "R x", "R y", "R z")


def table_one(res: Results, conditions: Sequence[str], name: str, which: str) -> Table:
    t = Table(
        name,
        f"Table I analogue — {which}: estimators × metrics on lost steps, pooled over "
        f"{', '.join(conditions)}",
        ["estimator", "seeds", "z-MSE", "z-MAE", "z-RMSE", "RMSE lost (mm)", "RMSE all (mm)"],
    )
    for row in res.rows:
        cells = []
        raw: dict[str, Any] = {"estimator": row.label}
        n = 0
        for key, digits in (
            ("z_mse", 4),
            ("z_mae", 4),
            ("z_rmse", 4),
            ("rmse_lost_mm", 3),
            ("rmse_all_mm", 3),
        ):
            m, s, n = res.stat(row, conditions, key)
            cells.append(fmt_pm(m, s, digits))
            raw[key], raw[f"{key}_std"] = m, s
        raw["seeds"] = n
        seeds = "— (deterministic)" if not row.neural else str(n)
        t.rows.append([row.label, seeds, *cells])
        t.raw.append(raw)
    return t


def _best_classical(res: Results) -> dict[str, float]:
    """Per condition, the lowest mean lost-step RMSE of the classical estimators."""
    out = {}
    for c in res.p.conditions:
        vals = [res.stat(r, [c], "rmse_lost_mm")[0] for r in res.rows if not r.neural]
        vals = [v for v in vals if not math.isnan(v)]
        out[c] = min(vals) if vals else float("nan")
    return out


def table_ratios(res: Results) -> Table:
    """Every estimator's lost-step RMSE over the best classical estimator's, per condition (the mean over
    seeds of a neural row over the best classical mean): < 1 is better than anything needing no training."""
    conds = list(res.p.conditions)
    best = _best_classical(res)
    t = Table("ratio_to_best_classical",
              "Ratio to the best classical estimator of each condition (RMSE on lost steps; < 1 is better)",
              ["estimator", *conds])
    for row in res.rows:
        ratios = {c: res.stat(row, [c], "rmse_lost_mm")[0] / best[c] for c in conds}
        t.rows.append([row.label, *[fmt(ratios[c], 3) for c in conds]])
        t.raw.append({"estimator": row.estimator, **ratios})
    return t


def table_folds(res: Results) -> Table | None:
    """Leave one user out: per test user, the proposed model's (and its combination's) lost-step RMSE over
    the best classical estimator's of that fold and condition (mean over seeds). The pooled ratio table
    hides which surgeons a model helps least; this shows it. ``None`` with one fold or no proposed model."""
    folds = sorted({k.fold for k in res.planned})
    if len(folds) < 2 or res.proposed() is None:
        return None
    conds = list(res.p.conditions)
    learned = [PROPOSED, *([COMBINED] if res.p.scores_combined else [])]

    def rmse(estimator: str, cond: str, fold: str) -> float:
        vals = [c["metrics"]["rmse_lost_mm"] for k, c in res.cells.items()
                if (k.estimator, k.variant, k.condition, k.fold) == (estimator, BASE, cond, fold)]
        return float(np.mean(vals)) if vals else float("nan")

    t = Table("ratio_by_fold", f"Per test user (leave one user out): {' and '.join(learned)} over the best "
              "classical estimator of each condition and fold (RMSE on lost steps; < 1 is better)",
              ["test user", "estimator", *conds])
    for fold in folds:
        best = {}
        for c in conds:
            vals = [v for v in (rmse(e, c, fold) for e in res.p.classical) if not math.isnan(v)]
            best[c] = min(vals) if vals else float("nan")
        user = fold.removeprefix("louo-")
        for est in learned:
            ratios = {c: rmse(est, c, fold) / best[c] for c in conds}
            t.rows.append([user, est, *[fmt(ratios[c], 3) for c in conds]])
            t.raw.append({"test user": user, "estimator": est, **ratios})
    return t


def table_per_condition(res: Results) -> Table:
    conds = list(res.p.conditions)
    t = Table(
        "rmse_lost_by_condition",
        "Primary metric per condition: RMSE (mm) on lost steps, mean ± std over seeds",
        ["estimator", *conds],
    )
    best_classical = _best_classical(res)
    for row in res.rows:
        raw: dict[str, Any] = {"estimator": row.label}
        cells = []
        for c in conds:
            m, s, _ = res.stat(row, [c], "rmse_lost_mm")
            cells.append(fmt_pm(m, s))
            raw[c], raw[f"{c}_std"] = m, s
        t.rows.append([row.label, *cells])
        t.raw.append(raw)
    prop = res.proposed()
    if prop is not None:
        ratios = {c: res.stat(prop, [c], "rmse_lost_mm")[0] / best_classical[c] for c in conds}
        t.rows.append([f"**{PROPOSED} / best classical**", *[fmt(ratios[c], 2) for c in conds]])
        t.raw.append({"estimator": f"{PROPOSED}/best_classical", **ratios})
    return t


def table_two(res: Results) -> Table:
    prop, base = res.proposed(), res.best_baseline()
    cols = [
        "condition",
        "estimator",
        "loss %",
        "RMSE lost (mm)",
        "RMSE all (mm)",
        "z-RMSE",
        *[f"acc {a} %" for a in AXIS_LABELS],
    ]
    t = Table(
        "table2_conditions",
        "Table II analogue — conditions × metrics on lost steps, "
        f"{PROPOSED} and the best baseline ({base.label if base else '—'}) side by side",
        cols,
    )
    for c in res.p.conditions:
        for row in [r for r in (prop, base) if r is not None]:
            seeds = [s for s in res.seeds(row) if res.complete(row, s, [c])]
            ms = [res.metrics(row, s, [c]) for s in seeds]
            if not ms:
                continue
            # one fold: the cell itself; several (LOUO): accuracy is per fold, shown as the mean over folds
            per_seed = [
                {
                    "loss": np.mean([m["loss_rate"] for m in x]),
                    "acc": {a: np.mean([m["accuracy_axis"][a] for m in x]) for a in TARGET_NAMES},
                    **pool(x),
                }
                for x in ms
            ]

            def agg(f, per_seed=per_seed):
                return mean_std([f(p) for p in per_seed])

            loss = agg(lambda p: 100 * p["loss"])
            vals = [
                agg(lambda p: p["rmse_lost_mm"]),
                agg(lambda p: p["rmse_all_mm"]),
                agg(lambda p: p["z_rmse"]),
            ]
            accs = [agg(lambda p, a=a: p["acc"][a]) for a in TARGET_NAMES]
            t.rows.append(
                [c, row.label, fmt(loss[0], 1), *[fmt_pm(*v) for v in vals], *[fmt(a[0], 1) for a in accs]]
            )
            t.raw.append(
                {
                    "condition": c,
                    "estimator": row.label,
                    "loss_pct": loss[0],
                    "rmse_lost_mm": vals[0][0],
                    "rmse_lost_mm_std": vals[0][1],
                    "rmse_all_mm": vals[1][0],
                    "z_rmse": vals[2][0],
                    **{f"accuracy_{a}": v[0] for a, v in zip(TARGET_NAMES, accs, strict=True)},
                    "seeds": len(per_seed),
                }
            )
    return t


def table_gap(res: Results) -> Table:
    labels = [b[0] for b in GAP_BINS]
    t = Table(
        "rmse_by_gap",
        "RMSE (mm) on lost steps by frames since the last received packet, pooled over "
        "every condition, mean over seeds",
        ["estimator", *labels],
    )
    for row in res.rows:
        pooled = res.pooled(row, res.p.conditions)
        vals = {b: mean_std([p["rmse_by_gap"][b]["rmse_mm"] for p in pooled])[0] for b in labels}
        steps = {f"steps_{b}": (pooled[0]["rmse_by_gap"][b]["steps"] if pooled else 0) for b in labels}
        t.rows.append([row.label, *[fmt(vals[b], 2) for b in labels]])
        t.raw.append({"estimator": row.label, **vals, **steps})
    return t


def table_playout(res: Results) -> tuple[Table, Table]:
    ds = list(res.p.playout_delays)
    rm = Table(
        "playout_rmse",
        "RMSE (mm) on lost steps vs playout delay D (frames; the estimate of tick t "
        "may use packets ≤ t + D), pooled per condition set, mean over seeds",
        ["estimator", "conditions", *[f"D = {d}" for d in ds]],
    )
    acc = Table(
        "playout_accuracy",
        "Mean per-axis accuracy (%) on lost steps vs playout delay D (frames), "
        "mean over the conditions of the set and over seeds",
        ["estimator", "conditions", *[f"D = {d}" for d in ds]],
    )
    for name, conds in condition_sets(res):
        for row in res.rows:
            r_vals = {d: res.stat(row, conds, "rmse_lost_mm", playout=d)[0] for d in ds}
            a_vals = {}
            for d in ds:
                per = [
                    np.mean([m["accuracy_mean"] for m in res.metrics(row, s, conds, playout=d)])
                    for s in res.seeds(row)
                    if res.complete(row, s, conds)
                ]
                a_vals[d] = mean_std(per)[0]
            rm.rows.append([row.label, name, *[fmt(r_vals[d]) for d in ds]])
            rm.raw.append({"estimator": row.label, "conditions": name, **{f"D{d}": r_vals[d] for d in ds}})
            acc.rows.append([row.label, name, *[fmt(a_vals[d], 1) for d in ds]])
            acc.raw.append({"estimator": row.label, "conditions": name, **{f"D{d}": a_vals[d] for d in ds}})
    return rm, acc


def table_ablation(res: Results) -> Table:
    sets = [("all", list(res.p.conditions)), ("c1–c6", res.study), ("b1–b3", res.burst)]
    sets = [(n, c) for n, c in sets if c]
    cols = ["variant", "change", "seeds", *[f"RMSE lost (mm), {n}" for n, _ in sets], "Δ vs Informer (all)"]
    t = Table(
        "ablation",
        f"Ablation of {PROPOSED}: each row changes one switch of the base Informer (trainer defaults); every "
        f"neural row over the same training seeds 0..{res.p.n_ablation_seeds - 1}",
        cols,
    )
    base = res.proposed()
    prior = next((r for r in res.rows if r.estimator == "damped-velocity"), None)  # fitted as a baseline
    base_label = "base Informer (λ1 = 0, network features on, position MSE, no projection, linear stage on)"
    rows = [(base, base_label)] if base else []
    rows += [(r, r.label) for r in res.ablation_rows]
    if prior is not None:
        rows.append((prior, "damped-velocity baseline (g, τ fitted on c1–c6 as a classical estimator)"))
    seeds = list(range(res.p.n_ablation_seeds))  # the base Informer over the variants' seeds only
    ref = res.stat(base, res.p.conditions, "rmse_lost_mm", seeds=seeds)[0] if base else float("nan")
    for row, change in rows:
        vals = [res.stat(row, c, "rmse_lost_mm", seeds=seeds) for _, c in sets]
        delta = 100 * (vals[0][0] / ref - 1) if ref and not math.isnan(ref) else float("nan")
        n = vals[0][2]
        name = row.variant if row.variant != BASE else row.estimator
        t.rows.append(
            [
                name,
                change,
                "—" if not row.neural else str(n),
                *[fmt_pm(m, s) for m, s, _ in vals],
                "reference" if row is base else (fmt(delta, 1) + " %"),
            ]
        )
        t.raw.append(
            {
                "variant": name,
                "change": change,
                "seeds": n,
                **{f"rmse_lost_mm_{n_}": v[0] for (n_, _), v in zip(sets, vals, strict=True)},
                "delta_pct": None if row is base else delta,
            }
        )
    return t


def table_timings(out: Path, res: Results) -> tuple[Table, dict[str, float]]:
    t = Table(
        "timings",
        "Wall-clock per stage (seconds, as computed; cached cells keep their original time)",
        ["stage", "what", "seconds"],
    )
    totals: dict[str, float] = {}
    records = _task_records(out)
    for ck in sorted((out / "checkpoints").glob("*/train_result.json")):
        d = json.loads(ck.read_text())
        worker = records.get(f"train:{ck.parent.name}", {}).get("worker", "")
        stop = f", stopped by {d['stopped_by']}" if d.get("stopped_by") not in (None, "steps") else ""
        label = (f"train {ck.parent.name} ({d['steps']} steps, best at {d['best_step']}{stop}"
                 f"{', on ' + worker if worker else ''})")
        t.rows.append(["training", label, fmt(d["elapsed_s"], 1)])
        t.raw.append({"stage": "training", "what": label, "seconds": d["elapsed_s"], "steps": d["steps"],
                      "worker": worker, "stopped_by": d.get("stopped_by")})
        totals["training"] = totals.get("training", 0.0) + d["elapsed_s"]
    per_est: dict[str, float] = {}
    for k, c in res.cells.items():
        name = k.estimator if k.variant == BASE else f"{k.estimator}:{k.variant}"
        per_est[name] = per_est.get(name, 0.0) + c["elapsed_s"]
    for name, s in per_est.items():
        t.rows.append(["evaluation", f"{name} (scoring all its cells)", fmt(s, 1)])
        t.raw.append({"stage": "evaluation", "what": name, "seconds": s})
    totals["evaluation"] = sum(per_est.values())
    log = out / "runs.json"
    for i, r in enumerate(json.loads(log.read_text()) if log.is_file() else []):
        what = (
            f"invocation {i + 1} ({r['started']}): data {fmt(r['data_s'], 1)} s, grid "
            f"{fmt(r['grid_s'], 1)} s, {r['cells_computed']} cell(s) computed, "
            f"{len(r['models_trained'])} model(s) trained"
        )
        t.rows.append(["whole run", what, fmt(r.get("total_s") or (r["data_s"] + (r["grid_s"] or 0.0)), 1)])
        t.raw.append({"stage": "whole run", "what": what, "seconds": r.get("total_s")})
    return t, totals


def _task_records(out: Path) -> dict[str, dict]:
    path = out / "tasks.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def table_workers(out: Path) -> Table:
    """Per worker: trainings and cells it ran, its busy seconds (``tasks.json``: latest run of each), and
    the time between its tasks (from its first start to its last end, minus busy): an upper bound on what
    the engine costs (Dask's scheduling and transfers, plus any wait for a training a cell needs)."""
    t = Table("workers", "Work per worker (latest run of each task; busy = time inside the tasks; between = "
              "first start to last end, minus busy)", ["worker", "trainings", "cells", "busy s", "between s",
                                                        "between / busy %"])
    rows: dict[str, dict] = {}
    for r in _task_records(out).values():
        row = rows.setdefault(r["worker"], {"trainings": 0, "cells": 0, "busy": 0.0, "spans": []})
        row["trainings" if r["kind"] == "train" else "cells"] += 1
        row["busy"] += r["elapsed_s"]
        row["spans"].append((r["started"], r["started"] + r["elapsed_s"]))
    for w in sorted(rows):
        row = rows[w]
        span = max(e for _, e in row["spans"]) - min(s for s, _ in row["spans"])
        between = max(0.0, span - row["busy"])
        pct = 100 * between / row["busy"] if row["busy"] > 0 else float("nan")
        t.rows.append([w, str(row["trainings"]), str(row["cells"]), fmt(row["busy"], 1), fmt(between, 1),
                       fmt(pct, 2)])
        t.raw.append({"worker": w, "trainings": row["trainings"], "cells": row["cells"],
                      "busy_s": row["busy"], "between_s": between, "between_pct": pct})
    return t


@dataclass
class ReportTables:
    """Every table of one report, in the order the report shows them; ``totals``: seconds per stage."""

    table_one: list[Table]  # one per condition set (study, burst-stress)
    per_condition: Table
    ratios: Table
    table_two: Table
    gap: Table
    playout_rmse: Table
    playout_accuracy: Table
    ablation: Table
    timings: Table
    workers: Table
    totals: dict[str, float] = field(default_factory=dict)
    #: the safe-output tables (``report_safety``): coverage, coverage by gap, governor, r_max
    safety: list[Table] = field(default_factory=list)
    #: per test user (leave one user out only)
    folds: Table | None = None

    def all(self) -> list[Table]:
        return [*self.table_one, self.per_condition, self.ratios, *([self.folds] if self.folds else []),
                self.table_two, self.gap, *self.safety,
                self.playout_rmse, self.playout_accuracy, self.ablation, self.timings, self.workers]


def compute_tables(res: Results, out: Path) -> ReportTables:
    """Every table of the report of ``res`` (``out``: the benchmark directory, for the training timings)."""
    t1 = [table_one(res, res.study, "table1_study_conditions", "study conditions")] if res.study else []
    if res.burst:
        t1.append(table_one(res, res.burst, "table1_burst_conditions", "burst-stress conditions"))
    play_rmse, play_acc = table_playout(res)
    timings, totals = table_timings(out, res)
    return ReportTables(t1, table_per_condition(res), table_ratios(res), table_two(res), table_gap(res),
                        play_rmse, play_acc,
                        table_ablation(res), timings, table_workers(out), totals, safety_tables(res),
                        table_folds(res))
