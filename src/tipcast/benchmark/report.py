"""``DIR/report.md`` (+ ``DIR/tables/*.csv|json`` behind every table, ``DIR/figures/*.png``) from the cells.

The report only reads finished cells (``grid.load_cells``); a partial run gives a partial report that says
which cells are missing. Every number comes from a cell, i.e. from ``evaluate``; pooling over conditions is
exact (``tables.pool``).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tipcast.benchmark import figures
from tipcast.benchmark.grid import BASE, PRIOR, BenchmarkConfig, CellKey, load_cells, plan
from tipcast.benchmark.profiles import ALL_ABLATIONS, PROPOSED
from tipcast.benchmark.tables import Table, fmt, fmt_pm, mean_std, pool
from tipcast.io import write_text
from tipcast.kinematics.schema import TARGET_NAMES
from tipcast.kinematics.splits import Split
from tipcast.protocol.metrics import GAP_BINS

AXIS_LABELS = ("L x", "L y", "L z", "R x", "R y", "R z")

#: what a reader must know about a profile's numbers before reading them
PROFILE_NOTES = {
    "quick": "Profile `quick` (`make run`) checks the *pipeline* end to end in minutes: each neural model "
    "trains for ~25 s, so it barely moves away from its damped-velocity prior, and K = 1 trace is noisy. "
    "Do not read these numbers as what the models can do: that is the `full` profile.",
    "full": "Profile `full`: the protocol as written (K = 5 traces, 3 training seeds, the trainer's default "
    "budget); the ablation variants are trained with seed 0 only, and the ablation table compares them with "
    "the base Informer's seed 0.",
}


@dataclass(frozen=True)
class Row:
    """One estimator line: a classical estimator, a neural model, or an ablation variant of the Informer."""

    estimator: str
    variant: str
    label: str
    neural: bool


class Results:
    """The finished cells of one benchmark, indexed for the tables."""

    def __init__(self, cfg: BenchmarkConfig, cells: dict[CellKey, dict], planned: Sequence[CellKey]) -> None:
        self.cfg = cfg
        self.p = cfg.profile
        self.cells = cells
        self.planned = list(planned)
        self.missing = [k for k in planned if k not in cells]
        self.rows = [Row(e, BASE, e, False) for e in self.p.classical]
        self.rows += [Row(m, BASE, m, True) for m in self.p.neural]
        self.ablation_rows = [Row(PROPOSED, a.name, a.label, True) for a in self.p.ablations]
        if self.p.ablations:
            self.ablation_rows.append(
                Row(
                    PROPOSED,
                    PRIOR,
                    "prior alone: the Informer's own damped-velocity prior "
                    "(g, τ from its checkpoint), no network",
                    True,
                )
            )
        self.study = [c for c in self.p.conditions if not c.startswith("b")]
        self.burst = [c for c in self.p.conditions if c.startswith("b")]

    def metrics(
        self, row: Row, seed: int | None, conditions: Sequence[str], playout: int | None = None
    ) -> list[dict]:
        out = []
        for k, c in self.cells.items():
            if (k.estimator, k.variant, k.seed, k.condition in conditions) == (
                row.estimator,
                row.variant,
                seed,
                True,
            ):
                out.append(c["metrics"] if playout is None else c["playout"][str(playout)])
        return out

    def seeds(self, row: Row) -> list[int | None]:
        return sorted(
            {k.seed for k in self.cells if (k.estimator, k.variant) == (row.estimator, row.variant)},
            key=lambda s: -1 if s is None else s,
        )

    def complete(self, row: Row, seed: int | None, conditions: Sequence[str]) -> bool:
        n_folds = len({k.fold for k in self.planned})
        return len(self.metrics(row, seed, conditions)) == len(conditions) * n_folds

    def pooled(
        self,
        row: Row,
        conditions: Sequence[str],
        playout: int | None = None,
        seeds: Sequence[int] | None = None,
    ) -> list[dict]:
        """One pooled dict per seed (of ``seeds``, default all) whose cells over ``conditions`` (all folds)
        are all finished."""
        return [
            pool(self.metrics(row, s, conditions, playout))
            for s in self.seeds(row)
            if self.complete(row, s, conditions) and (seeds is None or s is None or s in seeds)
        ]

    def stat(
        self,
        row: Row,
        conditions: Sequence[str],
        key: str,
        playout: int | None = None,
        seeds: Sequence[int] | None = None,
    ) -> tuple[float, float | None, int]:
        vals = [p[key] for p in self.pooled(row, conditions, playout, seeds)]
        m, s = mean_std(vals)
        return m, s, len(vals)

    def best_baseline(self) -> Row | None:
        """The non-Informer estimator with the lowest RMSE on lost steps pooled over every condition."""
        cands = [
            (self.stat(r, self.p.conditions, "rmse_lost_mm")[0], r)
            for r in self.rows
            if r.estimator != PROPOSED
        ]
        cands = [(v, r) for v, r in cands if not math.isnan(v)]
        return min(cands, key=lambda x: x[0])[1] if cands else None

    def proposed(self) -> Row | None:
        return next((r for r in self.rows if r.estimator == PROPOSED), None)


# --- tables -----------------------------------------------------------------------------------------------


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


def table_per_condition(res: Results) -> Table:
    conds = list(res.p.conditions)
    t = Table(
        "rmse_lost_by_condition",
        "Primary metric per condition: RMSE (mm) on lost steps, mean ± std over seeds",
        ["estimator", *conds],
    )
    best_classical: dict[str, float] = {}
    for c in conds:
        vals = [res.stat(r, [c], "rmse_lost_mm")[0] for r in res.rows if not r.neural]
        vals = [v for v in vals if not math.isnan(v)]
        best_classical[c] = min(vals) if vals else float("nan")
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


def condition_sets(res: Results) -> list[tuple[str, list[str]]]:
    """The condition sets pooled apart: the study's (c*) and the burst-stress ones (b*)."""
    sets = [("c1–c6", res.study), ("b1–b3", res.burst)]
    return [(n, c) for n, c in sets if c]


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


# --- the document -------------------------------------------------------------------------------------------


def _timings(out: Path, res: Results) -> tuple[Table, dict[str, float]]:
    t = Table(
        "timings",
        "Wall-clock per stage (seconds, as computed; cached cells keep their original time)",
        ["stage", "what", "seconds"],
    )
    totals: dict[str, float] = {}
    for ck in sorted((out / "checkpoints").glob("*/train_result.json")):
        d = json.loads(ck.read_text())
        label = f"train {ck.parent.name} ({d['steps']} steps, best at {d['best_step']})"
        t.rows.append(["training", label, fmt(d["elapsed_s"], 1)])
        t.raw.append({"stage": "training", "what": label, "seconds": d["elapsed_s"], "steps": d["steps"]})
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


def _split_lines(folds: dict[str, Split]) -> list[str]:
    lines = []
    for fid, s in folds.items():
        lines.append(
            f"  - `{fid}`: train users {', '.join(s.users.train)} ({len(s.train)} trials), validation "
            f"{', '.join(s.users.val)} ({len(s.val)}), test {', '.join(s.users.test)} "
            f"({len(s.test)} trials: {', '.join(t.name for t in s.test[:12])}"
            f"{' …' if len(s.test) > 12 else ''})"
        )
    return lines


def write_report(
    cfg: BenchmarkConfig, out: Path | str, folds: dict[str, Split], command: str = "", figures_on: bool = True
) -> Path:
    """Render ``out/report.md``, ``out/tables/`` and ``out/figures/`` from the finished cells."""
    t0 = time.perf_counter()
    out = Path(out)
    planned = plan(cfg, list(folds))
    res = Results(cfg, load_cells(out, planned), planned)
    p = cfg.profile
    tables_dir = out / "tables"

    t1 = [table_one(res, res.study, "table1_study_conditions", "study conditions")] if res.study else []
    if res.burst:
        t1.append(table_one(res, res.burst, "table1_burst_conditions", "burst-stress conditions"))
    t_cond, t2, t_gap = table_per_condition(res), table_two(res), table_gap(res)
    t_play_rmse, t_play_acc = table_playout(res)
    t_abl = table_ablation(res)
    t_time, totals = _timings(out, res)
    for t in [*t1, t_cond, t2, t_gap, t_play_rmse, t_play_acc, t_abl, t_time]:
        t.write(tables_dir)

    prop, base = res.proposed(), res.best_baseline()
    fig_paths: dict[str, Path | None] = {}
    if figures_on:
        first_fold = next(iter(folds.values()))
        fig_paths = figures.write_all(res, first_fold, out, prop, base)

    L: list[str] = []
    L.append(f"# tipcast benchmark — profile `{p.name}`\n")
    if command:
        L.append(f"Command: `{command.replace(' --report-only', '')}`\n")
    if res.missing:
        L.append(
            f"**Partial report: {len(res.missing)} of {len(planned)} cells are not computed yet** (rerun the "
            "same command to finish; finished cells are kept). Rows with missing cells show fewer seeds "
            "or —.\n"
        )
    L.append("## How to read this\n")
    if p.name in PROFILE_NOTES:
        L.append(PROFILE_NOTES[p.name] + "\n")
    L.append(f"- Data: {cfg.data_label}. Split by user (no surgeon in two splits):")
    L += _split_lines(folds)
    L.append(
        f"- Conditions: {', '.join(p.conditions)} (PROTOCOL.md: c1..c6 the study's, b1..b3 long-burst "
        f"stress). Each test trial is scored under K = {p.traces} loss traces per condition (trace seeds "
        f"0..{p.traces - 1}), the same traces for every estimator; metrics pool all scored steps."
    )
    L.append(
        "- Classical estimators are fitted (closed form) on the training users' streams under "
        "c1..c6 (trace seed 0), exactly as `tipcast evaluate` fits them; they are deterministic, so they "
        'have **no seed spread** ("± —").'
    )
    L.append(
        f"- Neural models ({', '.join(p.neural)}) are trained by `tipcast.training` on the training users, "
        f"early-stopped and chosen on the validation user only, with {p.seeds} seed(s) "
        f"(0..{p.seeds - 1}); numbers are the mean ± sample std over seeds. Training budget overrides of "
        f"this profile: `{json.dumps(p.train)}` (the rest: the trainer's defaults)."
    )
    L.append(
        "- Every number is `tipcast.benchmark.evaluate.evaluate` on one (estimator, condition) cell: the "
        "same as `tipcast evaluate` for the same estimator / checkpoint (`DIR/checkpoints/<model>/`) and "
        "condition. Pooling over several conditions is exact: the RMSE over the union of their lost steps."
    )
    if cfg.train_task is None and not cfg.louo:
        data_opt = "" if cfg.data is None else f" --data {cfg.data} --task {cfg.task}"
        L.append(
            f"- To check a number: `tipcast evaluate{data_opt} --traces {p.traces} --conditions "
            f"{','.join(p.conditions)} --checkpoint {out}/checkpoints/{PROPOSED}.base.s0.protocol` prints "
            "the same per-condition numbers for the classical estimators and that checkpoint."
        )
    L.append(
        "- Primary metric: RMSE in mm on lost steps, both arms and all axes. z-metrics: positions "
        "standardised per axis with the training mean/std (the study's units), on lost steps."
    )
    L.append(
        "- Per-axis accuracy (Table II) = 100·(1 − RMSE_axis / STD_axis) on the lost steps of that "
        "condition, STD of the ground truth over those steps (PROTOCOL.md). Holding the last value "
        "already scores > 90 % by this formula: it is reported for comparability, never as the headline."
    )
    L.append(
        f"- Timings: training {fmt(totals.get('training', 0.0), 0)} s, evaluation "
        f"{fmt(totals.get('evaluation', 0.0), 0)} s in total (per stage below).\n"
    )

    for t in t1:
        L += [f"## {t.title}\n", t.markdown(), ""]
    L.append(
        "Table I pools per condition set: the study's conditions and the burst-stress ones are kept apart "
        "because the long bursts' errors (mm) would dominate any pooled MSE. CSV/JSON: `tables/`.\n"
    )
    L += [f"## {t_cond.title}\n", t_cond.markdown(), ""]
    L += [
        f"## {t2.title}\n",
        t2.markdown(),
        "",
        "Mean over seeds; `loss %` is the measured loss rate of the traces. Accuracy per axis "
        "(L/R = left/right PSM) on the lost steps of that condition. The best baseline is the estimator "
        f"other than {PROPOSED} (classical or neural) with the lowest RMSE on lost steps pooled over every "
        "condition.\n",
    ]

    def fig(key: str, caption: str) -> None:
        path = fig_paths.get(key)
        if path is not None:
            L.append(f"![{caption}](figures/{path.name})\n")
            L.append(f"*{caption}*\n")

    L.append("## Fig. 2 analogue — the loss channel\n")
    fig(
        "fig2",
        f"Loss pattern over 1000 steps of test trial {next(iter(folds.values())).test[0].name} under "
        f"{p.figure_condition} (trace 0), and the original vs the received (corrupted: a lost packet "
        "arrives as zeros) left-PSM x/y/z; lost intervals shaded.",
    )
    L.append(f"## Fig. 4 analogue — predictions under bursty loss ({p.figure_condition})\n")
    fig(
        "fig4",
        f"Predicted vs true left-PSM x/y/z over 200 test steps under {p.figure_condition}: "
        f"{PROPOSED} (seed 0) and the best baseline ({base.label if base else '—'}); lost steps shaded.",
    )
    L.append("## Error vs frames since the last packet\n")
    fig(
        "gap",
        "RMSE (mm, log scale) on lost steps by frames since the last received packet, pooled over every "
        "condition (top), and relative to the damped-velocity prior the neural models correct (bottom): "
        "where learned models must earn their place.",
    )
    L += [t_gap.markdown(), ""]
    L.append("## Accuracy vs playout delay D\n")
    L.append(
        "A fixed playout delay of D frames lets the estimate of tick t use packets ≤ t + D "
        "(`tipcast.benchmark.playout.FixedLag`, a generic wrapper): a lost tick whose outage ends within "
        "D frames keeps the estimator's own causal estimate plus a linear correction ramp that pins it to "
        "the next packet (0 at the previous packet — or, in an outage longer than D + 1, D + 1 frames "
        "before the packet — rising to the estimator's miss at the packet); other lost ticks keep the "
        "causal estimate. For hold-last that is linear interpolation between packets. The ramp is linear "
        "whatever the estimator, so for an extrapolator whose error grows faster than linearly it can "
        "over-correct mid-outage at large D. The neural models are *not* retrained for a lag. D = 0 is "
        "the causal protocol (same numbers as above).\n"
    )
    L += [
        f"### {t_play_rmse.title}\n",
        t_play_rmse.markdown(),
        "",
        f"### {t_play_acc.title}\n",
        t_play_acc.markdown(),
        "",
    ]
    fig("playout", "RMSE (mm) on lost steps vs playout delay D, pooled per condition set.")
    L += [f"## {t_abl.title}\n", t_abl.markdown(), ""]
    L.append(
        "Δ is relative to the base Informer over all conditions (positive = worse). Objective-term weights "
        "(`tipcast.benchmark.profiles.ALL_ABLATIONS`) are set by order of magnitude, not tuned. Not ablated: "
        "the encoder loss L_enc (the trainer does not pass encoder latents to the objective). The last two "
        "rows separate what the network adds from the prior it corrects.\n"
    )
    if len(p.ablations) < len(ALL_ABLATIONS):
        L.append(
            f"Profile `{p.name}` runs a reduced ablation "
            f"({', '.join(a.name for a in p.ablations) or 'none'}); the `full` profile runs every switch.\n"
        )
    L += [f"## {t_time.title}\n", t_time.markdown(), ""]
    L.append(f"Report rendered in {time.perf_counter() - t0:.1f} s.\n")
    if res.missing:
        L.append("## Missing cells\n")
        L += [f"- `{k.id}`" for k in res.missing[:50]]
        if len(res.missing) > 50:
            L.append(f"- … and {len(res.missing) - 50} more")
        L.append("")
    return write_text("\n".join(L) + "\n", out / "report.md")
