"""Score estimators on the protocol: fit once on the training users, then condition × K traces × test trial.

Training streams (what ``fit`` sees): every training trial sent through each of ``fit_conditions`` (by
default ``FIT_CONDITIONS`` = the study's six conditions c1..c6, whatever is evaluated) with trace seed
``FIT_SEED`` (= 0). The burst-stress conditions b1..b3 are left out of fitting on purpose: they are a stress
test of estimators fitted on the study's channel (with them in, the damped-velocity fit drops to τ ≈ 4 and
the lost-step velocity gain to ≈ 0.14, tuned to outages the study's conditions never have). They are
training users' trials, so they never overlap the test traces. The test users' trials are only ever passed
to ``estimate``.

Test streams: each test trial through each condition with seeds 0..K-1; every estimator sees the same
streams, and each (estimator, condition) cell pools all scored steps of all trials × traces
(``compute_metrics``).

Everything stays in memory: ``iter_cells`` yields one ``Cell`` per (estimator, condition) — its metrics and
the streams and estimates they were computed from — and ``evaluate`` is the list of them. Writing is a
separate step: ``save_predictions(DIR, cells)`` writes one ``.npz`` per (estimator, condition, trial, trace):
``DIR/<estimator>__<condition>__<trial>__trace<seed>.npz`` holding ``truth`` (T×6, metres), ``estimate``
(T×6), ``received`` (T, bool) and, so that the metrics can be recomputed from the files alone, ``estimator``,
``condition``, ``trial``, ``trace``, ``train_mean`` and ``train_std``. ``metrics_from_predictions(DIR)``
recomputes every cell (tests check it equals the cells' metrics).

Error bound and governor (issue 11, PROTOCOL.md "Error bounds and the governor"), only when asked
(``safety=Safety(...)``; without it every number and key is as before): after fitting, each estimator's
``tipcast.safety`` bound is calibrated on the validation user C only (fresh traces of all nine conditions,
seeds ``CAL_SEEDS``) — or taken as given (a checkpoint's ``calibration.json``) — and every cell's streams are
stepped through bound (and governor, limits from the training users) in the order a receiver running on would
meet them (all trials of trace 0, then trace 1, ...). The cell's metrics gain ``interval_metrics``' keys
(``coverage_lost``, ``radius_mean_mm``, ``oracle_radius_mm``, ``coverage_by_gap``) and, with the governor,
``governor_metrics``' keys. This module only wires the public ``tipcast.safety`` API.
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from tipcast.benchmark.tables import fmt, markdown
from tipcast.estimators import make_estimator
from tipcast.estimators.base import Estimator
from tipcast.io import save_npz
from tipcast.kinematics.schema import FRAME_RATE_HZ
from tipcast.kinematics.splits import Split
from tipcast.network import CONDITIONS
from tipcast.network.stream import ReceivedStream, stream_rate
from tipcast.protocol.metrics import GAP_BINS, compute_metrics
from tipcast.protocol.streams import FIT_CONDITIONS, fit_streams, make_streams, training_stats
from tipcast.safety import ConformalBound, Governor, Limits, bound_stream
from tipcast.safety.calibration import calibrate_bound
from tipcast.safety.evaluate import SafetyTrace, governor_metrics, interval_metrics

#: an estimator, a factory of one, or a registry name ("damped-velocity")
EstimatorSpec = Estimator | Callable[[], Estimator] | str


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.-]+", "_", text).strip("_") or "_"


def _instantiate(spec: EstimatorSpec) -> Estimator:
    est = (spec if isinstance(spec, Estimator) else make_estimator(spec) if isinstance(spec, str)
           else spec())
    if not isinstance(est, Estimator):
        raise TypeError(f"expected an Estimator, a factory returning one or a registry name, got "
                        f"{type(est).__name__}")
    return est


@dataclass(frozen=True)
class Cell:
    """One (estimator, condition) result: its metrics and what they were computed from.

    ``metrics``: the ``compute_metrics`` keys plus ``estimator``, ``condition``, ``split``, ``traces``,
    ``trials``, ``loss_rate_analytic`` (presets) and ``params`` (JSON-ready). ``streams[i]`` is the stream
    ``estimates[i]`` (T×6, metres) was estimated on; ``train_mean`` / ``train_std`` standardise the z-metrics.
    """

    metrics: dict
    streams: list[ReceivedStream]
    estimates: list[np.ndarray]
    train_mean: np.ndarray
    train_std: np.ndarray

# --- error bound and governor (opt-in) ---------------------------------------------------------------------

@dataclass
class Safety:
    """What ``iter_cells`` adds to each cell: the bound's columns (``intervals``) and/or the governor's.

    ``alpha``: 1 − the bound's level (the governor needs a bound too; 0.05 unless ``intervals``).
    ``r_max``: metres. ``preset``: ready calibrations keyed by ``id(estimator)`` (a checkpoint's
    ``calibration.json``); any other estimator is calibrated on the split's validation user after fitting.
    """

    alpha: float = 0.05
    intervals: bool = True
    governor: bool = False
    r_max: float = 0.025
    preset: dict[int, ConformalBound] = field(default_factory=dict)

    def bound_for(self, est: Estimator, split: Split) -> ConformalBound:
        preset = self.preset.get(id(est))
        if preset is not None and abs(preset.alpha - self.alpha) < 1e-12:
            return preset
        return calibrate_bound(est, split, self.alpha)


def _receiver_order(streams: Sequence[ReceivedStream]) -> list[int]:
    """Stream indices in the order a receiver running on meets them: every trial of trace 0, then 1, ...
    (the bound's online update carries over from stream to stream; meeting the same trial twice in a row
    would flatter it)."""
    return sorted(range(len(streams)), key=lambda i: (streams[i].seed, i))


@dataclass(frozen=True)
class BoundInputs:
    """What a bound needs from the estimator beyond its estimates, per stream: the lost tables (feedback
    "own") and the error head's scales (``bound.scaled``); None where the bound needs none."""

    tables: list[np.ndarray] | None
    scales: list[np.ndarray] | None


def bound_inputs(est: Estimator, streams: Sequence[ReceivedStream], bound: ConformalBound) -> BoundInputs:
    """The estimator's lost tables (feedback "own") and error scales (with an error head) of each stream,
    from one pass per stream where the estimator shares it."""
    own = bound.feedback == "own"
    if not own and not bound.scaled:
        return BoundInputs(None, None)
    pairs = [est.lost_tables_and_scales(s, bound.reference.horizon, scales=bound.scaled) for s in streams]
    return BoundInputs([t for t, _ in pairs] if own else None,
                       [sc for _, sc in pairs] if bound.scaled else None)


def safety_columns(streams: Sequence[ReceivedStream], estimates: Sequence[np.ndarray], bound: ConformalBound,
                   safety: Safety, limits: Limits | None,
                   admitted: Sequence[np.ndarray] | None = None,
                   inputs: BoundInputs | None = None) -> tuple[dict, list[SafetyTrace]]:
    """Bound (and governor) through ``streams`` causally, tick by tick; the columns and the traces (in the
    streams' order). ``estimates`` are the estimator's own (``estimate`` equals stepping it: the contract).
    ``admitted``: per stream, the ticks whose frame the estimator's gate let through
    (``Estimator.admitted``; default ``received``): a refused frame is a lost tick for the bound and the
    governor, as for the estimator, and is scored as one. ``inputs``: the estimator's lost tables and error
    scales per stream (``bound_inputs``), which a bound with feedback "own" or an error head needs."""
    bound = ConformalBound.from_dict(bound.to_dict())  # the online update restarts for each cell
    governed = safety.governor and limits is not None
    receiveds = [s.received for s in streams] if admitted is None else [np.asarray(a, bool) for a in admitted]
    radii: list[np.ndarray] = [np.empty(0)] * len(streams)
    for i in _receiver_order(streams):
        s, rec = streams[i], receiveds[i]
        radii[i] = bound_stream(bound, s if admitted is None else replace(s, received=rec), estimates[i],
                                None if inputs is None or inputs.tables is None else inputs.tables[i],
                                None if inputs is None or inputs.scales is None else inputs.scales[i])
    if governed:
        assert limits is not None
        done = command_traces(estimates, radii, receiveds, limits, safety.r_max)
    else:
        done = [SafetyTrace(e, r, e, np.zeros((len(e), 2), dtype=np.int8), rec)
                for e, r, rec in zip(estimates, radii, receiveds, strict=True)]
    truths = [s.truth for s in streams]
    out: dict = {}
    if safety.intervals:
        out.update(interval_metrics(truths, done, receiveds, alpha=bound.alpha, rate_hz=bound.rate_hz))
    if governed:
        out.update(governor_metrics(truths, done, receiveds, limits))
    return out, done


def command_traces(estimates: Sequence[np.ndarray], radii: Sequence[np.ndarray],
                   receiveds: Sequence[np.ndarray], limits: Limits, r_max: float) -> list[SafetyTrace]:
    """The governor (``r_max`` metres) on given estimates and radii, one fresh stream each: the traces. The
    bound is not rerun, so a sweep of ``r_max`` costs only the governor's ticks."""
    gov = Governor(limits, r_max=r_max)
    out = []
    for est, rad, rec in zip(estimates, radii, receiveds, strict=True):
        gov.reset()
        cmd, state = np.empty_like(est), np.zeros((len(est), 2), dtype=np.int8)
        for t in range(len(est)):
            cmd[t], state[t] = gov.step(est[t], rad[t], bool(rec[t]))
        out.append(SafetyTrace(est, rad, cmd, state, np.asarray(rec, bool)))
    return out


def fit_estimator(est: Estimator, train_streams: Sequence[ReceivedStream], split: Split,
                  fit_conditions: Sequence[str] | None = None) -> Estimator:
    """``est.fit(train_streams)``; an estimator whose ``fit`` also takes ``weight_streams`` (``combined``:
    its loss scale, starting weights and η, γ) gets the validation user's streams (same conditions and seed
    as the training streams): a free choice, so made on user C, never on the test users."""
    if "weight_streams" in inspect.signature(est.fit).parameters:
        val = fit_streams(split.val, list(FIT_CONDITIONS if fit_conditions is None else fit_conditions))
        return est.fit(train_streams, weight_streams=val or None)  # type: ignore[call-arg]
    return est.fit(train_streams)


def iter_cells(estimators: EstimatorSpec | Sequence[EstimatorSpec], split: Split, conditions: Sequence[str],
               traces: int = 5, *, fit: bool = True, fit_conditions: Sequence[str] | None = None,
               eval_set: str = "test", progress: bool = True, safety: Safety | None = None) -> Iterator[Cell]:
    """Fit each estimator once on the training users' streams, then yield its ``Cell`` of every condition.

    ``estimators``: one ``Estimator`` (or a zero-argument factory) or a list of them. ``fit=False`` scores
    already-fitted estimators as they are (e.g. a neural model loaded from a checkpoint); their training
    mean (output before the first packet, never scored) is left as it is. ``eval_set``: "test" (the
    protocol) or "val". A generator, so that a caller that only keeps the metrics holds one cell's
    estimates at a time. ``safety``: add the bound's / governor's columns (module docstring).
    """
    if traces < 1:
        raise ValueError(f"traces must be >= 1, got {traces}")
    if eval_set not in ("test", "val"):
        raise ValueError(f"eval_set must be 'test' or 'val', got {eval_set!r}")
    one = isinstance(estimators, Estimator | str) or not isinstance(estimators, Sequence)
    specs = [estimators] if one else list(estimators)
    conditions = list(conditions)
    fit_conditions = list(FIT_CONDITIONS if fit_conditions is None else fit_conditions)
    eval_trials = getattr(split, eval_set)
    train_mean, train_std = training_stats(split.train)

    bar = tqdm(total=len(specs) * len(conditions), desc="evaluate", unit="cell", disable=not progress)
    train_streams: list[ReceivedStream] | None = None
    test_streams: dict[str, list[ReceivedStream]] = {}
    for spec in specs:
        est = _instantiate(spec)
        if fit:
            if train_streams is None:
                bar.set_postfix_str("training streams")
                train_streams = fit_streams(split.train, fit_conditions)
            bar.set_postfix_str(f"fit {est.name}")
            fit_estimator(est, train_streams, split, fit_conditions)
        bound = None if safety is None else safety.bound_for(est, split)
        limits = Limits.from_trials(split.train) if safety is not None and safety.governor else None
        for condition in conditions:
            bar.set_postfix_str(f"{est.name} {condition}")
            if condition not in test_streams:
                test_streams[condition] = make_streams(eval_trials, condition, range(traces))
            streams = test_streams[condition]
            estimates = [est.estimate(s) for s in streams]
            metrics = compute_metrics([s.truth for s in streams], estimates, [s.received for s in streams],
                                      train_mean, train_std, stream_rate(streams, "evaluate"))
            if bound is not None:
                metrics.update(safety_columns(streams, estimates, bound, safety, limits,
                                              [est.admitted(s) for s in streams],
                                              bound_inputs(est, streams, bound))[0])
            preset = CONDITIONS.get(condition)
            yield Cell(
                metrics={
                    "estimator": est.name,
                    "condition": condition,
                    "split": eval_set,
                    **metrics,
                    "loss_rate_analytic": None if preset is None else float(preset.loss_rate),
                    "traces": traces,
                    "trials": [t.name for t in eval_trials],
                    "params": est.fitted_params(),
                },
                streams=streams, estimates=estimates, train_mean=train_mean, train_std=train_std,
            )
            bar.update(1)
    bar.close()


def evaluate(estimators: EstimatorSpec | Sequence[EstimatorSpec], split: Split, conditions: Sequence[str],
             traces: int = 5, *, fit: bool = True, fit_conditions: Sequence[str] | None = None,
             eval_set: str = "test", progress: bool = True, safety: Safety | None = None) -> list[Cell]:
    """Every ``Cell`` of ``iter_cells`` (same arguments), in (estimator, condition) order."""
    return list(iter_cells(estimators, split, conditions, traces, fit=fit, fit_conditions=fit_conditions,
                           eval_set=eval_set, progress=progress, safety=safety))


def prediction_name(estimator: str, condition: str, trial: str, trace: int) -> str:
    """The ``.npz`` file name of one saved prediction."""
    return f"{_slug(estimator)}__{_slug(condition)}__{_slug(trial)}__trace{trace}.npz"


def save_predictions(directory: Path | str, cells: Iterable[Cell]) -> list[Path]:
    """Write every stream's estimate of ``cells`` as one ``.npz`` (atomically); returns the paths."""
    out = Path(directory)
    paths = []
    for cell in cells:
        est, cond = cell.metrics["estimator"], cell.metrics["condition"]
        for s, e in zip(cell.streams, cell.estimates, strict=True):
            paths.append(save_npz(out / prediction_name(est, cond, s.trial.name, s.seed),
                                  truth=s.truth, estimate=e, received=s.received,
                                  estimator=np.str_(est), condition=np.str_(cond),
                                  trial=np.str_(s.trial.name), trace=np.int64(s.seed),
                                  train_mean=cell.train_mean, train_std=cell.train_std,
                                  rate_hz=np.float64(s.trial.rate_hz)))
    return paths


def metrics_from_predictions(directory: Path | str) -> dict[tuple[str, str], dict]:
    """Every (estimator, condition) cell's metrics, recomputed from the files ``save_predictions`` wrote."""
    groups: dict[tuple[str, str], list[dict]] = {}
    files = sorted(Path(directory).glob("*.npz"))
    if not files:
        raise FileNotFoundError(f"no .npz prediction files in {directory}")
    for path in files:
        with np.load(path, allow_pickle=False) as z:
            item = {k: z[k] for k in z.files}
        groups.setdefault((str(item["estimator"]), str(item["condition"])), []).append(item)
    out = {}
    for key, items in groups.items():
        # files written before the rate was stored are JIGSAWS' (30 Hz)
        out[key] = compute_metrics([i["truth"] for i in items], [i["estimate"] for i in items],
                                   [i["received"] for i in items], items[0]["train_mean"],
                                   items[0]["train_std"], float(items[0].get("rate_hz", FRAME_RATE_HZ)))
    return out


# --- tables (for the CLI and BENCHMARKS.md): ``results`` are the cells' ``metrics`` dicts ------------------

def markdown_table(results: Sequence[dict], key: str = "rmse_lost_mm", digits: int = 2) -> str:
    """Estimators × conditions table of one scalar metric, as a Markdown table."""
    estimators = list(dict.fromkeys(r["estimator"] for r in results))
    conditions = list(dict.fromkeys(r["condition"] for r in results))
    cell = {(r["estimator"], r["condition"]): fmt(r[key], digits) for r in results}
    rows = [[e, *(cell.get((e, c), "") for c in conditions)] for e in estimators]
    return markdown(["estimator", *conditions], rows)


def loss_rate_table(results: Sequence[dict]) -> str:
    """Measured vs analytic loss rate per condition (the traces are the same for every estimator)."""
    first: dict[str, dict] = {}
    for r in results:
        first.setdefault(r["condition"], r)
    rows = []
    for c, r in first.items():
        analytic = None if r["loss_rate_analytic"] is None else 100 * r["loss_rate_analytic"]
        rows.append([c, fmt(100 * r["loss_rate"], 1), fmt(analytic, 1), str(r["lost_steps"])])
    return markdown(["condition", "measured loss %", "analytic loss %", "lost steps"], rows)


def summary_table(results: Sequence[dict]) -> str:
    """Other metrics per (estimator, condition): all-step RMSE, z metrics (lost steps), mean R² and
    accuracy over the 6 targets (lost steps)."""
    rows = []
    for r in results:
        r2 = float(np.mean(list(r["r2_axis"].values())))
        acc = float(np.mean(list(r["accuracy_axis"].values())))
        rows.append([r["estimator"], r["condition"], fmt(r["rmse_all_mm"], 2), fmt(r["z_mse"], 4),
                     fmt(r["z_mae"], 4), fmt(r["z_rmse"], 4), fmt(r2, 3), fmt(acc, 1)])
    return markdown(["estimator", "condition", "rmse_all_mm", "z_mse", "z_mae", "z_rmse", "mean R² (lost)",
                     "mean accuracy % (lost)"], rows)


def gap_table(results: Sequence[dict]) -> str:
    """RMSE mm on lost steps by frames since the last received packet, one row per (estimator, condition)."""
    labels = [b[0] for b in GAP_BINS]
    rows = [[r["estimator"], r["condition"], *(fmt(r["rmse_by_gap"][b]["rmse_mm"], 2) for b in labels)]
            for r in results]
    return markdown(["estimator", "condition", *labels], rows)


#: (key, header, scale, digits) of the bound's and the governor's columns, in table order
INTERVAL_COLUMNS = (("coverage_lost", "coverage lost %", 100, 1), ("radius_mean_mm", "radius mm", 1, 2),
                    ("oracle_radius_mm", "oracle radius mm", 1, 2))
GOVERNOR_COLUMNS = (("cmd_rmse_lost_mm", "cmd RMSE lost mm", 1, 2),
                    ("cmd_rmse_all_mm", "cmd RMSE all mm", 1, 2),
                    ("cmd_max_step_mm", "cmd max step mm", 1, 2),
                    ("truth_step_p999_mm", "truth step p99.9 mm", 1, 2),
                    ("limit_violations", "violations", 1, 0), ("held_fraction", "held %", 100, 1),
                    ("lost_over_5mm", "cmd lost > 5 mm %", 100, 1))


def safety_table(results: Sequence[dict]) -> str:
    """The bound's and the governor's columns per (estimator, condition): those the rows have."""
    cols = [c for c in INTERVAL_COLUMNS + GOVERNOR_COLUMNS if results and c[0] in results[0]]
    rows = [[r["estimator"], r["condition"], *(fmt(scale * r[k], d) for k, _, scale, d in cols)]
            for r in results]
    return markdown(["estimator", "condition", *(h for _, h, _, _ in cols)], rows)


def report_markdown(results: Sequence[dict], gaps: bool = True) -> str:
    """All tables of a run, with headings (what the CLI prints and writes to results.md)."""
    parts = ["### RMSE (mm) on lost steps (primary)", markdown_table(results),
             "### Loss rate of the traces", loss_rate_table(results),
             "### Other metrics (z_*, R², accuracy on lost steps; rmse_all on all scored steps)",
             summary_table(results)]
    if gaps:
        parts += ["### RMSE (mm) by frames since the last received packet", gap_table(results)]
    if results and ("coverage_lost" in results[0] or "cmd_rmse_lost_mm" in results[0]):
        parts += ["### Error bound (coverage and mean radius on lost steps) and governor (command stream)",
                  safety_table(results)]
    return "\n\n".join(parts)


__all__ = [
    "Cell", "Safety", "command_traces", "evaluate", "gap_table", "iter_cells", "loss_rate_table",
    "markdown_table", "metrics_from_predictions", "prediction_name", "report_markdown", "safety_columns",
    "safety_table", "save_predictions", "summary_table",
]
