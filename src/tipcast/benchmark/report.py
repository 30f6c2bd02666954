"""``DIR/report.md`` (+ ``DIR/tables/*.csv|json`` behind every table, ``DIR/figures/*.png``) from the cells.

The report only reads finished cells (``grid.load_cells``); a partial run gives a partial report that says
which cells are missing. Every number comes from a cell, i.e. from ``evaluate``; pooling over conditions is
exact (``tables.pool``). What numbers: ``report_tables`` (over ``results.Results``); this module is the
prose around them, one function per section, each returning its Markdown lines.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from tipcast.benchmark import figures
from tipcast.benchmark.grid import BenchmarkConfig, calibration_seeds, load_cells, plan
from tipcast.benchmark.profiles import ALL_ABLATIONS, PROPOSED
from tipcast.benchmark.report_safety import safety_rows
from tipcast.benchmark.report_tables import ReportTables, compute_tables, table_per_condition
from tipcast.benchmark.results import Results, Row
from tipcast.benchmark.tables import Table, fmt
from tipcast.io import write_text
from tipcast.kinematics.splits import Split

#: what a reader must know about a profile's numbers before reading them
PROFILE_NOTES = {
    "quick": "Profile `quick` (`make run`) checks the *pipeline* end to end in minutes: each neural model "
    "trains for ~25 s, so it barely moves away from its damped-velocity prior, and K = 1 trace is noisy. "
    "Do not read these numbers as what the models can do: that is the `full` profile.",
    "full": "Profile `full`: the protocol as written (K = 5 traces, 3 training seeds, the trainer's default "
    "budget); the ablation variants are trained with seed 0 only, and the ablation table compares them with "
    "the base Informer's seed 0.",
}

FigurePaths = dict[str, Path | None]


def _table(t: Table, level: str = "##") -> list[str]:
    return [f"{level} {t.title}\n", t.markdown(), ""]


def _figure(paths: FigurePaths, key: str, caption: str) -> list[str]:
    """The image and its caption, or nothing when the figure was not drawn (figures off, inputs missing)."""
    path = paths.get(key)
    return [] if path is None else [f"![{caption}](figures/{path.name})\n", f"*{caption}*\n"]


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


def section_title(cfg: BenchmarkConfig, res: Results, command: str) -> list[str]:
    """Title, the command that made the run and, for a partial run, how many cells are missing."""
    L = [f"# tipcast benchmark — profile `{cfg.profile.name}`\n"]
    if command:
        L.append(f"Command: `{command.replace(' --report-only', '')}`\n")
    if res.missing:
        L.append(
            f"**Partial report: {len(res.missing)} of {len(res.planned)} cells are not computed yet** (rerun "
            "the same command to finish; finished cells are kept). Rows with missing cells show fewer seeds "
            "or —.\n"
        )
    return L


def _protocol_lines(cfg: BenchmarkConfig) -> list[str]:
    """How the estimators were fitted / trained and scored."""
    p = cfg.profile
    return [
        f"- Conditions: {', '.join(p.conditions)} (PROTOCOL.md: c1..c6 the study's, b1..b3 long-burst "
        f"stress). Each test trial is scored under K = {p.traces} loss traces per condition (trace seeds "
        f"0..{p.traces - 1}), the same traces for every estimator; metrics pool all scored steps.",
        "- Classical estimators are fitted (closed form) on the training users' streams under "
        "c1..c6 (trace seed 0), exactly as `tipcast evaluate` fits them; they are deterministic, so they "
        'have **no seed spread** ("± —").',
        f"- Neural models ({', '.join(p.neural)}) are trained by `tipcast.training` on the training users, "
        f"early-stopped and chosen on the validation user only, with {p.seeds} seed(s) "
        f"(0..{p.seeds - 1}); numbers are the mean ± sample std over seeds. Training budget overrides of "
        f"this profile: `{json.dumps(p.train)}` (the rest: the trainer's defaults).",
        "- Every number is `tipcast.benchmark.evaluate.evaluate` on one (estimator, condition) cell: the "
        "same as `tipcast evaluate` for the same estimator / checkpoint (`DIR/checkpoints/<model>/`) and "
        "condition. Pooling over several conditions is exact: the RMSE over the union of their lost steps.",
    ]


def _check_line(cfg: BenchmarkConfig, out: Path) -> list[str]:
    """The `tipcast evaluate` command that reprints a cell's numbers (protocol split only)."""
    if cfg.train_task is not None or cfg.louo:
        return []
    p = cfg.profile
    data_opt = "" if cfg.data is None else f" --data {cfg.data} --task {cfg.task}"
    data_opt += "".join(f" --data {d}" for d in cfg.extra_data)
    data_opt += f" --rate {cfg.rate_hz:g}" if cfg.rate_hz else ""
    if cfg.test_users and cfg.val_users:
        data_opt += f" --test-users {','.join(cfg.test_users)} --val-users {','.join(cfg.val_users)}"
    return [
        f"- To check a number: `tipcast evaluate{data_opt} --traces {p.traces} --conditions "
        f"{','.join(p.conditions)} --checkpoint {out}/checkpoints/{PROPOSED}.base.s0.protocol` prints "
        "the same per-condition numbers for the classical estimators and that checkpoint."
    ]


def section_how_to_read(
    cfg: BenchmarkConfig, out: Path, folds: dict[str, Split], totals: dict[str, float]
) -> list[str]:
    """What the data, split, conditions, fitting, metrics and timings of this run are."""
    L = ["## How to read this\n"]
    if cfg.profile.name in PROFILE_NOTES:
        L.append(PROFILE_NOTES[cfg.profile.name] + "\n")
    L.append(f"- Data: {cfg.data_label}. Split by user (no surgeon in two splits):")
    L += _split_lines(folds)
    L += _protocol_lines(cfg)
    L += _check_line(cfg, out)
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
    return L


def section_tables_one_and_conditions(tables: ReportTables) -> list[str]:
    """Table I (per condition set), the per-condition primary metric, Table II."""
    L: list[str] = []
    for t in tables.table_one:
        L += _table(t)
    L.append(
        "Table I pools per condition set: the study's conditions and the burst-stress ones are kept apart "
        "because the long bursts' errors (mm) would dominate any pooled MSE. CSV/JSON: `tables/`.\n"
    )
    L += _table(tables.per_condition)
    L += _table(tables.ratios)
    if tables.folds is not None:
        L += _table(tables.folds)
    L += _table(tables.table_two)
    L += [
        "Mean over seeds; `loss %` is the measured loss rate of the traces. Accuracy per axis "
        "(L/R = left/right PSM) on the lost steps of that condition. The best baseline is the estimator "
        f"other than {PROPOSED} (classical or neural) with the lowest RMSE on lost steps pooled over every "
        "condition.\n",
    ]
    return L


def section_figures(
    cfg: BenchmarkConfig, folds: dict[str, Split], paths: FigurePaths, base: Row | None, gap: Table
) -> list[str]:
    """Fig. 2 (the loss channel), Fig. 4 (predictions under bursty loss), error vs frames since a packet."""
    p = cfg.profile
    L = ["## Fig. 2 analogue — the loss channel\n"]
    L += _figure(
        paths,
        "fig2",
        f"Loss pattern over 1000 steps of test trial {next(iter(folds.values())).test[0].name} under "
        f"{p.figure_condition} (trace 0), and the original vs the received (corrupted: a lost packet "
        "arrives as zeros) left-PSM x/y/z; lost intervals shaded.",
    )
    L.append(f"## Fig. 4 analogue — predictions under bursty loss ({p.figure_condition})\n")
    L += _figure(
        paths,
        "fig4",
        f"Predicted vs true left-PSM x/y/z over 200 test steps under {p.figure_condition}: "
        f"{PROPOSED} (seed 0) and the best baseline ({base.label if base else '—'}); lost steps shaded.",
    )
    L.append("## Error vs frames since the last packet\n")
    L += _figure(
        paths,
        "gap",
        "RMSE (mm, log scale) on lost steps by frames since the last received packet, pooled over every "
        "condition (top), and relative to the damped-velocity prior the neural models correct (bottom): "
        "where learned models must earn their place.",
    )
    return [*L, gap.markdown(), ""]


def section_safety(cfg: BenchmarkConfig, tables: ReportTables, paths: FigurePaths) -> list[str]:
    """The error bound's coverage and the governor's command (issue 11): four tables and two figures, a
    table of every estimator's bound where the profile scores them all, and one per test user with folds."""
    if not any(t.rows for t in tables.safety):
        return []
    p = cfg.profile
    seeds = ", ".join(str(s) for s in calibration_seeds(p))
    L = ["## Safe output: the error bound and the governor\n"]
    L.append(
        "Every estimate gets a radius per arm (`tipcast.safety`: split conformal per band of frames since "
        "the last packet, normalised by the recent shadow error of a damped-velocity reference, with an "
        "online update from the bounded estimator's own shadows: what it would have output at each "
        "received tick had the packets since an earlier one been lost). It is calibrated for 95 % on the "
        "validation "
        f"user only (every condition, trace seeds {seeds}) — never on the test users — and scored here on "
        "the same test streams as the tables above, exactly as `tipcast evaluate --intervals 0.95 "
        "--governor` scores it. The governor turns (estimate, radius) into the command sent to the robot: "
        "it never breaks the step, speed, acceleration and workspace limits learned from the training users, "
        "and holds (brakes to rest) while the radius exceeds r_max. The target of the issue: coverage "
        "94–96 % on every condition, radius ≤ 1.1 × the oracle's.\n"
    )
    if p.name in ("quick",):
        L.append(f"(Profile `{p.name}`: K = {p.traces} trace(s), so one trial's bursts move these numbers by "
                 "points; the calibration has few streams per band.)\n")
    for t in tables.safety[:3]:
        L += _table(t, "###")
    L += _figure(
        paths,
        "safety_burst",
        f"Through the longest burst of the first test trial under {p.figure_condition} (trace 0): the "
        "estimate with its 95 % bound (shaded: ± the 3-D radius on one axis, a conservative band), the "
        "governor's command and the truth (top); the left arm's 3-D error of estimate and command against "
        "the radius, ticks held marked (bottom).",
    )
    L += _table(tables.safety[3], "###")
    L += _figure(
        paths,
        "safety_r_max",
        f"r_max trade-off under {p.figure_condition}: holding more of the outage (smaller r_max) against the "
        "command's lost-step error and its share of lost steps more than 5 mm off.",
    )
    # every estimator's bound (the full profile scores them all), and per test user on the LOUO folds
    for t in tables.safety[4:]:
        L += _table(t, "###")
    return L


def section_playout(tables: ReportTables, paths: FigurePaths) -> list[str]:
    """Accuracy vs playout delay D: what the fixed-lag wrapper does, its two tables and figure."""
    L = ["## Accuracy vs playout delay D\n"]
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
    L += _table(tables.playout_rmse, "###") + _table(tables.playout_accuracy, "###")
    caption = "RMSE (mm) on lost steps vs playout delay D, pooled per condition set."
    return L + _figure(paths, "playout", caption)


def section_ablation(cfg: BenchmarkConfig, tables: ReportTables) -> list[str]:
    """The ablation table and what its rows mean."""
    p = cfg.profile
    L = _table(tables.ablation)
    L.append(
        "Δ is relative to the base Informer over all conditions (positive = worse). Objective-term weights "
        "(`tipcast.benchmark.profiles.ALL_ABLATIONS`) are set by order of magnitude, not tuned. Not in this "
        "grid: the encoder loss L_enc (wired, off by default; its ablation on user C is "
        "`benchmarks/encoder_loss.py`, in BENCHMARKS.md). The last two rows separate what the network adds "
        "from the prior it corrects.\n"
    )
    if len(p.ablations) < len(ALL_ABLATIONS):
        L.append(
            f"Profile `{p.name}` runs a reduced ablation "
            f"({', '.join(a.name for a in p.ablations) or 'none'}); the `full` profile runs every switch.\n"
        )
    return L


def section_missing(res: Results) -> list[str]:
    """The cells not computed yet (at most 50 named)."""
    if not res.missing:
        return []
    L = ["## Missing cells\n"]
    L += [f"- `{k.id}`" for k in res.missing[:50]]
    if len(res.missing) > 50:
        L.append(f"- … and {len(res.missing) - 50} more")
    return [*L, ""]


def classical_table(cfg: BenchmarkConfig, out: Path | str, folds: dict[str, Split]) -> Table:
    """The classical estimators' lost-step RMSE per condition from the finished cells: the first result a
    run shows (``run_benchmark``), before any model is trained."""
    classical = dataclasses.replace(cfg, profile=dataclasses.replace(cfg.profile, neural=(), ablations=()))
    planned = plan(classical, list(folds))
    return table_per_condition(Results(classical, load_cells(out, planned), planned))


def write_report(
    cfg: BenchmarkConfig, out: Path | str, folds: dict[str, Split], command: str = "", figures_on: bool = True
) -> Path:
    """Render ``out/report.md``, ``out/tables/`` and ``out/figures/`` from the finished cells."""
    t0 = time.perf_counter()
    out = Path(out)
    planned = plan(cfg, list(folds))
    res = Results(cfg, load_cells(out, planned), planned)
    tables = compute_tables(res, out)
    for t in tables.all():
        t.write(out / "tables")
    prop, base = res.proposed(), res.best_baseline()
    paths: FigurePaths = {}
    if figures_on:
        paths = figures.write_all(res, next(iter(folds.values())), out, prop, base, safety_rows(res))

    L = section_title(cfg, res, command)
    L += section_how_to_read(cfg, out, folds, tables.totals)
    L += section_tables_one_and_conditions(tables)
    L += section_figures(cfg, folds, paths, base, tables.gap)
    L += section_safety(cfg, tables, paths)
    L += section_playout(tables, paths)
    L += section_ablation(cfg, tables)
    L += _table(tables.timings)
    if tables.workers.rows:
        L += _table(tables.workers)
    L.append(f"Report rendered in {time.perf_counter() - t0:.1f} s.\n")
    L += section_missing(res)
    return write_text("\n".join(L) + "\n", out / "report.md")
