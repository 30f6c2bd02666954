"""The benchmark grid: every (estimator, seed, condition[, fold]) result is a cell, cached on disk, resumable.

Layout of a benchmark directory ``DIR``:

- ``DIR/benchmark.json``: the config (profile, data, tasks, folds) and a fingerprint of the data. A rerun
  with a different config in the same ``DIR`` is refused (``BenchmarkConfigError``): cells never mix.
- ``DIR/checkpoints/<model>.<variant>.s<seed>.<fold>/``: one trainer run directory per trained model
  (``best.pt``/``last.pt`` from ``tipcast.training``, written atomically by the trainer).
  ``train_result.json`` is written (atomically) only after the trainer returns, so its presence means
  "trained"; without it the trainer is called again with ``resume=True`` and continues from ``last.pt``.
- ``DIR/cells/<estimator>.<variant>.s<seed>.<condition>.<fold>.json``: one finished cell (written atomically:
  tmp file + ``os.replace``, so a half-written cell never has the final name). A cell holds the metrics
  ``tipcast.benchmark.evaluate.evaluate`` computes for that estimator and condition, plus the fixed-lag
  (playout delay) metrics of the same estimates. The bursty figure condition also keeps one trace's
  predictions in ``<cell id>.fig.npz`` (written before the cell, so a finished cell always has it).

Computing a cell (``run_cell``) and storing it (``CellCache.write``) are separate: ``run_cell`` is a function
of (config, key, fitted estimator, fold) that returns the cell dict, with the estimates in memory.

Numbers: each cell calls ``evaluate(estimator, split, [condition], traces=K, fit=False)`` on an estimator
fitted exactly as ``evaluate`` fits it (training users, ``FIT_CONDITIONS``, trace seed ``FIT_SEED``), so a
cell equals what ``tipcast evaluate`` prints for the same estimator / checkpoint and condition (tested).

Safe output (issue 11): every cell of an un-ablated estimator of the profile's ``safety`` set (every
estimator in ``full``; damped velocity, the Informer and ``combined`` in the small profiles) also carries
``safety``: the error bound's and the governor's metrics (``tipcast.benchmark.evaluate.safety_columns``,
what ``evaluate --intervals 0.95 --governor`` adds), computed on the same streams and estimates. The bound
is calibrated once per model on the validation user only (``calibrate_bound``: every condition, the first
``calibration_seeds`` of ``CAL_SEEDS``: as many fresh traces as the profile scores test traces, at most
five) and kept beside the cells (``DIR/calibrations/<model id>.json``, written by ``schedule.cell_task``).
The figure condition's cell also sweeps the governor's hold threshold over ``R_MAX_SWEEP_MM`` on the same
radii. A cached cell without ``safety`` (made before it existed) counts as not finished and is recomputed.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tipcast.benchmark.evaluate import (
    Safety,
    bound_inputs,
    command_traces,
    evaluate,
    fit_estimator,
    safety_columns,
)
from tipcast.benchmark.playout import fixed_lag
from tipcast.benchmark.profiles import COMBINED, PROPOSED, Ablation, Profile
from tipcast.estimators import DampedVelocity, Estimator, make_estimator
from tipcast.io import save_npz, write_json
from tipcast.kinematics.splits import Split
from tipcast.network.stream import stream_rate
from tipcast.protocol.folds import load_folds as protocol_folds
from tipcast.protocol.metrics import compute_metrics
from tipcast.protocol.streams import fit_streams
from tipcast.safety import ConformalBound, Limits
from tipcast.safety.calibration import CAL_SEEDS, calibrate_bound
from tipcast.safety.evaluate import governor_metrics

BASE = "base"  # variant name of the un-ablated models
#: ablation variant: the base Informer's own damped-velocity prior (g, τ from its checkpoint), no network
PRIOR = "prior-alone"
FORMAT = "tipcast-benchmark-v1"
#: the governor's hold threshold r_max (mm; ∞: never hold) swept on the figure condition's cells
R_MAX_SWEEP_MM = (5.0, 10.0, 25.0, 50.0, math.inf)


class BenchmarkConfigError(ValueError):
    """``DIR`` already holds a benchmark made with another config."""


@dataclass(frozen=True)
class BenchmarkConfig:
    """Everything the cells of one benchmark directory depend on."""

    profile: Profile
    data: str | None = None  # JIGSAWS root; None = the built-in synthetic set
    task: str = "Knot_Tying"
    train_task: str | None = None  # cross-task: train (and validate) on this task ...
    test_task: str | None = None  # ... and test on this one
    louo: bool = False  # the 8 leave-one-user-out folds instead of the protocol split
    # several --data, one rate, named users (kinematics.sources); left out of to_dict at their defaults,
    # so a benchmark directory written before they existed still resumes
    extra_data: tuple[str, ...] = ()
    rate_hz: float | None = None
    test_users: tuple[str, ...] | None = None
    val_users: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if (self.train_task is None) != (self.test_task is None):
            raise ValueError("--train-task and --test-task go together (cross-task generalisation)")
        if self.train_task is not None and self.data is None:
            raise ValueError("--train-task/--test-task need --data (the synthetic set has a single task)")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["profile"] = self.profile.to_dict()
        for key in ("extra_data", "rate_hz", "test_users", "val_users"):
            if d[key] in ((), [], None):
                del d[key]
        return json.loads(json.dumps(d))  # tuples -> lists, so it compares equal to what JSON reads back

    @property
    def data_label(self) -> str:
        if self.data is None:
            return "built-in synthetic data (tipcast.kinematics.synthetic_task, seed 0)"
        if self.train_task:
            return f"{self.data}: train/val on {self.train_task}, test on {self.test_task}"
        extra = "".join(f" + {d}" for d in self.extra_data)
        return f"{self.data}/{self.task}{extra}" + (f" at {self.rate_hz:g} Hz" if self.rate_hz else "")


@dataclass(frozen=True)
class CellKey:
    estimator: str
    variant: str  # BASE or an ablation name
    seed: int | None  # training seed; None for the classical (deterministic) estimators
    condition: str
    fold: str  # "protocol" or "louo-<test user>"

    @property
    def model_id(self) -> str:
        s = "-" if self.seed is None else str(self.seed)
        return f"{self.estimator}.{self.variant}.s{s}.{self.fold}"

    @property
    def id(self) -> str:
        s = "-" if self.seed is None else str(self.seed)
        return f"{self.estimator}.{self.variant}.s{s}.{self.condition}.{self.fold}"

    @property
    def neural(self) -> bool:
        return self.seed is not None


def load_folds(cfg: BenchmarkConfig) -> dict[str, Split]:
    """The folds ``cfg`` runs on (``tipcast.protocol.folds.load_folds``)."""
    return protocol_folds(cfg.data, cfg.task, cfg.louo, cfg.train_task, cfg.test_task, cfg.extra_data,
                          cfg.rate_hz, cfg.test_users, cfg.val_users)


# --- plan --------------------------------------------------------------------------------------------------


def plan(cfg: BenchmarkConfig, folds: Sequence[str]) -> list[CellKey]:
    """Every cell, in the order they are computed: the headline first (classical, then the Informer of
    every seed, then the deep baselines), the ablations last, so a partial run is already useful."""
    p = cfg.profile
    cells: list[CellKey] = []
    for fold in folds:
        for name in p.classical:
            cells += [CellKey(name, BASE, None, c, fold) for c in p.conditions]
        order = [m for m in p.neural if m == PROPOSED] + [m for m in p.neural if m != PROPOSED]
        for seed in range(p.seeds):
            for model in order:
                cells += [CellKey(model, BASE, seed, c, fold) for c in p.conditions]
            if p.scores_combined:
                cells += [CellKey(COMBINED, BASE, seed, c, fold) for c in p.conditions]
        for seed in range(p.n_ablation_seeds):
            for variant in [a.name for a in p.ablations] + ([PRIOR] if p.ablations else []):
                cells += [CellKey(PROPOSED, variant, seed, c, fold) for c in p.conditions]
    return cells


def train_config(profile: Profile, model: str, seed: int, ablation: Ablation | None = None):
    """The ``TrainConfig`` of one trained model: trainer defaults < profile budget < ablation switch."""
    from tipcast.training.config import TrainConfig  # local: loads torch; rendering a report must not

    d = TrainConfig(model=model, seed=seed).to_dict()
    for overrides in (profile.train, {} if ablation is None else ablation.overrides):
        for k, v in overrides.items():
            d[k] = {**d[k], **v} if isinstance(v, dict) and isinstance(d.get(k), dict) else v
    return TrainConfig.from_dict(d, source=f"benchmark profile {profile.name!r}")


# --- the cache ---------------------------------------------------------------------------------------------


class CellCache:
    """``DIR/cells/<id>.json``; only a complete, parseable file with the right key counts as finished."""

    def __init__(self, directory: Path | str, profile: Profile | None = None) -> None:
        self.dir = Path(directory)
        self.profile = profile  # given: a cell it wants the bound of, stored without one, is not finished

    def path(self, key: CellKey) -> Path:
        return self.dir / f"{key.id}.json"

    def fig_path(self, key: CellKey) -> Path:
        return self.dir / f"{key.id}.fig.npz"

    def load(self, key: CellKey) -> dict | None:
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            cell = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            return None  # unreadable: recompute it (atomic writes make this a disk problem, not ours)
        if self.profile is not None and wants_safety(key, self.profile) and "safety" not in cell:
            return None  # made before the bound and the governor were scored: recompute it
        return cell if cell.get("key") == asdict(key) else None

    def done(self, key: CellKey) -> bool:
        return self.load(key) is not None

    def write(self, key: CellKey, cell: dict) -> None:
        """Store a ``run_cell`` dict: its ``figure`` arrays (if any) first, so a finished cell has them."""
        cell = dict(cell)
        figure = cell.pop("figure", None)
        if figure is not None:
            save_npz(self.fig_path(key), **figure)
        write_json({"key": asdict(key), **cell}, self.path(key))


def check_config(out: Path, cfg: BenchmarkConfig, fingerprint: str) -> None:
    """Write ``DIR/benchmark.json``, or refuse when it holds another config / other data."""
    path = out / "benchmark.json"
    want = {"format": FORMAT, "config": cfg.to_dict(), "data_fingerprint": fingerprint}
    if path.is_file():
        try:
            have = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise BenchmarkConfigError(f"{path}: unreadable ({e}); use another --out") from e
        if have != want:
            diffs = _diff(have, want)
            raise BenchmarkConfigError(
                f"{out} holds a benchmark made with another config ({'; '.join(diffs[:6])}); its cells would "
                f"mix with this run's. Use another --out, or delete {out} to start over."
            )
        return
    write_json(want, path)


def _diff(a: Any, b: Any, where: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{where}.{k}" if where else k)
        return out
    return [] if a == b else [f"{where}: was {json.dumps(a)}, now {json.dumps(b)}"]


# --- running -----------------------------------------------------------------------------------------------


def _ablation(profile: Profile, name: str) -> Ablation | None:
    if name in (BASE, PRIOR):
        return None
    return next(a for a in profile.ablations if a.name == name)


def ensure_trained(
    out: Path, cfg: BenchmarkConfig, key: CellKey, split: Split, progress: bool
) -> tuple[Path, bool]:
    """Checkpoint dir of ``key``'s model; trains it (or resumes a killed training) unless finished."""
    # local: loads torch (a report renders without it); also what tests monkeypatch to skip training
    from tipcast.training.error_head import fit_checkpoint_head, supports_error_head
    from tipcast.training.trainer import train

    ck = out / "checkpoints" / key.model_id
    marker = ck / "train_result.json"
    if marker.is_file():
        return ck, False
    tcfg = train_config(cfg.profile, key.estimator, key.seed, _ablation(cfg.profile, key.variant))
    r = train(tcfg, split.train, split.val, ck, resume=True, progress=progress)
    # as `tipcast train` does: the bound's error head, for a base network that has an output projection
    if key.variant == BASE and (ck / "best.pt").is_file() and supports_error_head(ck):
        fit_checkpoint_head(ck, split.train, seed=key.seed)
    write_json(
        {
            "model": key.estimator,
            "variant": key.variant,
            "seed": key.seed,
            "fold": key.fold,
            "best_score": r.best_score,
            "best_step": r.best_step,
            "steps": r.steps,
            "elapsed_s": r.elapsed_s,
            "steps_per_s": r.steps_per_s,
            "stopped_by": r.stopped_by,
            "config": tcfg.to_dict(),
            "history": r.history,
        },
        marker,
    )
    return ck, True


def build_estimator(
    out: Path, cfg: BenchmarkConfig, key: CellKey, split: Split, progress: bool
) -> tuple[Estimator, bool]:
    """A fitted estimator for ``key`` (classical: fitted as ``evaluate`` fits; neural: its checkpoint)."""
    if not key.neural:
        return make_estimator(key.estimator).fit(fit_streams(split.train)), False
    # local: both load torch, and grid is imported by the report, which must render without it
    from tipcast.estimators.neural import NeuralEstimator
    from tipcast.neural.checkpoint import load_checkpoint

    if key.variant == PRIOR:
        base_key = CellKey(key.estimator, BASE, key.seed, key.condition, key.fold)
        ck, trained = ensure_trained(out, cfg, base_key, split, progress)
        prior = load_checkpoint(ck)["prior"]
        return DampedVelocity(gain=prior["gain"], tau=prior["tau"]).fit(fit_streams(split.train)), trained
    if key.estimator == COMBINED:  # around the proposed model of the same seed, as ``evaluate --checkpoint``
        base_key = CellKey(PROPOSED, BASE, key.seed, key.condition, key.fold)
        ck, trained = ensure_trained(out, cfg, base_key, split, progress)
        comb = make_estimator(COMBINED, neural=NeuralEstimator.from_checkpoint(ck))
        return fit_estimator(comb, fit_streams(split.train), split), trained
    ck, trained = ensure_trained(out, cfg, key, split, progress)
    est = NeuralEstimator.from_checkpoint(ck)
    # what ``evaluate(fit=True)`` does for a loaded model: only the (unscored) pre-first-packet mean
    return est.fit(fit_streams(split.train)), trained


def _with_mean_accuracy(m: dict) -> dict:
    return {**m, "accuracy_mean": float(np.mean(list(m["accuracy_axis"].values())))}


def wants_safety(key: CellKey, profile: Profile) -> bool:
    """Whether the cell scores the bound and the governor: the un-ablated cells of the profile's ``safety``
    estimators."""
    return key.variant == BASE and profile.scores_safety(key.estimator)


def calibration_seeds(profile: Profile) -> tuple[int, ...]:
    """Trace seeds of the bound's calibration streams (validation user, every condition): as many fresh
    traces as the profile scores test traces, at most ``CAL_SEEDS`` (five, what ``evaluate`` uses)."""
    return tuple(CAL_SEEDS[: max(1, min(len(CAL_SEEDS), profile.traces))])


def calibrate_cell_bound(cfg: BenchmarkConfig, est: Estimator, split: Split) -> ConformalBound:
    """The bound of one model's cells, calibrated as ``evaluate --intervals 0.95`` does (validation user)."""
    return calibrate_bound(est, split, seeds=calibration_seeds(cfg.profile))


def _safety(cfg: BenchmarkConfig, key: CellKey, cell, est: Estimator, split: Split,
            bound: ConformalBound) -> tuple[dict, list]:
    """The cell's ``safety`` block (bound and governor metrics; the r_max sweep on the figure condition)
    and its traces."""
    limits = Limits.from_trials(split.train)
    admitted = [est.admitted(s) for s in cell.streams]
    safety = Safety(alpha=bound.alpha, governor=True)
    cols, traces = safety_columns(cell.streams, cell.estimates, bound, safety, limits, admitted,
                                  bound_inputs(est, cell.streams, bound))
    out: dict[str, Any] = {"metrics": cols, "calibration_seeds": list(calibration_seeds(cfg.profile))}
    if key.condition == cfg.profile.figure_condition:
        truths = [s.truth for s in cell.streams]
        radii = [tr.radius for tr in traces]
        sweep = {}
        for r_mm in R_MAX_SWEEP_MM:
            trs = command_traces(cell.estimates, radii, admitted, limits, r_mm / 1e3)
            sweep[str(r_mm)] = governor_metrics(truths, trs, admitted, limits)
        out["r_max_sweep"] = sweep
    return out, traces


def run_cell(cfg: BenchmarkConfig, key: CellKey, est: Estimator, split: Split,
             bound: ConformalBound | None = None) -> dict:
    """The cell dict of ``key``: ``evaluate``'s metrics and their fixed-lag (playout) variants, and (an
    un-ablated estimator) ``safety``, the bound's and the governor's. No I/O.

    A function of (config, key, the key's fitted estimator, its fold) alone, so that a scheduler can run it
    anywhere; ``CellCache.write`` stores what it returns. ``bound``: the model's calibrated bound, if the
    caller has it (``calibrate_cell_bound`` otherwise). The figure condition's cell also carries
    ``figure``: the first test trial's trace-0 arrays, for Fig. 4 and the bound's figure (kept beside the
    cell, not in its JSON).
    """
    t0 = time.perf_counter()
    [cell] = evaluate(est, split, [key.condition], traces=cfg.profile.traces, fit=False, progress=False)
    traces = None
    safety = None
    if wants_safety(key, cfg.profile):
        safety, traces = _safety(cfg, key, cell, est, split,
                                 calibrate_cell_bound(cfg, est, split) if bound is None else bound)
    truths = [s.truth for s in cell.streams]
    received = [s.received for s in cell.streams]
    playout = {}
    for D in cfg.profile.playout_delays:
        pairs = zip(cell.streams, cell.estimates, strict=True)
        lagged = [fixed_lag(e, s.trial.frames, s.received, D) for s, e in pairs]
        playout[str(D)] = _with_mean_accuracy(
            compute_metrics(truths, lagged, received, cell.train_mean, cell.train_std,
                            stream_rate(cell.streams, "grid"))
        )
    out: dict[str, Any] = {"metrics": cell.metrics, "playout": playout}
    if safety is not None:
        out["safety"] = safety
    if key.condition == cfg.profile.figure_condition:
        i = next(
            i for i, s in enumerate(cell.streams) if s.trial.name == split.test[0].name and s.seed == 0
        )
        s = cell.streams[i]
        out["figure"] = {
            "truth": s.truth,
            "estimate": cell.estimates[i],
            "received": s.received,
            "trial": np.str_(s.trial.name),
        }
        if traces is not None:
            out["figure"].update(radius=traces[i].radius, command=traces[i].command, state=traces[i].state)
    out["elapsed_s"] = time.perf_counter() - t0
    return out


def load_cells(out: Path | str, cells: Sequence[CellKey]) -> dict[CellKey, dict]:
    """The finished cells among ``cells`` (missing ones are left out)."""
    cache = CellCache(Path(out) / "cells")
    found = {}
    for k in cells:
        c = cache.load(k)
        if c is not None:
            found[k] = c
    return found
