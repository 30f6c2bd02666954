"""The benchmark grid as tasks: one per training, one per cell, run by ``tipcast.benchmark.engine``.

A training task trains one model (``grid.ensure_trained``: resumes a killed training, skips a finished one);
a cell task fits or loads its estimator and scores one (estimator, condition) with ``grid.run_cell``, then
writes the cell atomically. A cell depends on the training of its model (and the base model's, for the
"prior alone" variant), so the engine schedules trainings first wherever the cells run. Every task is a
function of (config, output folder, key) and the data alone, so ``--workers 1``, ``--workers N`` and a
resumed run compute the same cells and checkpoints.

Worker processes keep the loaded folds and the fitted estimators of the models they have scored in a
small per-process cache: nine cells of one model on one worker fit it once. The model's calibrated error
bound rides along in the same cache, and on disk (``DIR/calibrations/<model id>.json``, written atomically),
so a model is calibrated once per benchmark, whichever worker scores its cells and however often the run
is resumed.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from threadpoolctl import threadpool_limits

from tipcast.benchmark.engine import Task, TaskRecord, run_tasks
from tipcast.benchmark.grid import (
    BASE,
    PRIOR,
    BenchmarkConfig,
    CellCache,
    CellKey,
    build_estimator,
    calibrate_cell_bound,
    calibration_seeds,
    check_config,
    ensure_trained,
    load_folds,
    plan,
    run_cell,
    wants_safety,
)
from tipcast.benchmark.profiles import COMBINED, PROPOSED
from tipcast.estimators.base import Estimator
from tipcast.io import write_json
from tipcast.kinematics.splits import Split
from tipcast.protocol.folds import data_fingerprint
from tipcast.safety import ConformalBound
from tipcast.safety.calibration import load_calibration, save_calibration


@dataclass
class GridRun:
    """What one ``run_grid`` call did (the cells themselves are on disk)."""

    out: Path
    cells: list[CellKey]
    computed: list[str] = field(default_factory=list)  # cell ids computed by this call
    trained: list[str] = field(default_factory=list)  # model ids trained (or resumed) by this call
    elapsed_s: float = 0.0
    records: list[TaskRecord] = field(default_factory=list)


# --- the task functions (run on the workers) ---------------------------------------------------------------


#: per worker process: the folds of the configs it has run, and the fitted estimators of the last few models
#: it scored (a model's nine cells may reach a worker interleaved with another model's)
_FOLDS: dict[str, dict[str, Split]] = {}
_ESTIMATOR: dict[tuple[str, str, str], Estimator] = {}
_BOUND: dict[tuple[str, str, str], ConformalBound] = {}  # same keys: the model's calibrated bound
_MAX_ESTIMATORS = 4


def _split(cfg: BenchmarkConfig, fold: str, context: dict | None) -> Split:
    if context is not None:
        return context["folds"][fold]
    fid = json.dumps(cfg.to_dict(), sort_keys=True)
    if fid not in _FOLDS:
        _FOLDS.clear()
        _FOLDS[fid] = load_folds(cfg)
    return _FOLDS[fid][fold]


def train_task(cfg: BenchmarkConfig, out: str, key: dict, progress: bool = False,
               context: dict | None = None) -> dict[str, Any]:
    """Train (or resume) the model of ``key``; a finished training is left as it is."""
    k = CellKey(**key)
    with threadpool_limits(limits=1):  # see ``cell_task``
        _, trained = ensure_trained(Path(out), cfg, k, _split(cfg, k.fold, context), progress)
    return {"trained": trained}


def cell_task(cfg: BenchmarkConfig, out: str, key: dict, context: dict | None = None) -> dict[str, Any]:
    """Score one cell and write it (``CellCache``: the figure arrays first, then the cell JSON)."""
    k = CellKey(**key)
    split = _split(cfg, k.fold, context)
    cache_key = (out, json.dumps(cfg.to_dict(), sort_keys=True), k.model_id)
    est = _ESTIMATOR.get(cache_key)
    # One BLAS thread wherever the task runs: a multi-threaded BLAS sums in another order (the client has
    # two threads, a Dask worker one), so the linear stage's fit and the metrics would differ in the last
    # digits between --workers 1 and a cluster; torch gets its thread count from the configs.
    with threadpool_limits(limits=1):
        if est is None:
            est, _ = build_estimator(Path(out), cfg, k, split, False)
            if len(_ESTIMATOR) >= _MAX_ESTIMATORS:
                oldest = next(iter(_ESTIMATOR))
                del _ESTIMATOR[oldest]
                _BOUND.pop(oldest, None)
            _ESTIMATOR[cache_key] = est
        bound = None
        if wants_safety(k, cfg.profile):
            bound = _BOUND.get(cache_key)
            if bound is None:
                bound = _BOUND[cache_key] = model_bound(cfg, Path(out), k, est, split)
        cell = run_cell(cfg, k, est, split, bound)
    CellCache(Path(out) / "cells").write(k, cell)
    return {"elapsed_s": cell["elapsed_s"]}


def calibration_file(out: Path, key: CellKey) -> Path:
    return out / "calibrations" / f"{key.model_id}.json"


def model_bound(cfg: BenchmarkConfig, out: Path, key: CellKey, est: Estimator,
                split: Split) -> ConformalBound:
    """The model's bound from ``DIR/calibrations/`` or, the first time, calibrated and written there."""
    path = calibration_file(out, key)
    if path.is_file():
        try:
            return load_calibration(path)[0]
        except ValueError:
            pass  # unreadable: calibrate again (atomic writes make this a disk problem, not ours)
    bound = calibrate_cell_bound(cfg, est, split)
    save_calibration(path, bound, cfg.train_task or cfg.task, split, calibration_seeds(cfg.profile))
    return bound


# --- the plan as tasks -------------------------------------------------------------------------------------


def _training_keys(key: CellKey) -> list[CellKey]:
    """The trained models a cell needs: its own, or for "prior alone" the base model it takes g, τ from,
    or for the combination the proposed model it runs."""
    if not key.neural:
        return []
    if key.estimator == COMBINED:
        return [CellKey(PROPOSED, BASE, key.seed, key.condition, key.fold)]
    if key.variant == PRIOR:
        return [CellKey(key.estimator, BASE, key.seed, key.condition, key.fold)]
    return [key]


#: relative training time per step of each model at its defaults, one thread (measured on this box: the
#: ``medium`` profile's trainings, experiments/engine). Only a scheduling hint — the
#: trainings start longest first, so the last one to finish is not a long one that started late while the
#: other workers ran out of cells; no number depends on it, an unknown model counts as 1.
TRAIN_COST = {"transformer": 2.8, "informer": 1.7, "gru": 1.2, "tcn": 1.1, "lstm": 1.0, "rnn": 1.0}

#: classical estimators whose fit (a grid search over the filter's noises) costs far more than scoring a
#: cell: ~90 s against ~2.5 s in ``make run`` on the loaded 2-core box. Their first cell starts before the
#: other cells, and the rest depend on it, so Dask sends them to the worker that fitted it (a task goes where
#: its dependencies are; work stealing may still move one to an idle worker, which then fits its own copy)
#: instead of every worker fitting a copy at the same time. Scheduling only: the cells are the same.
FIT_ONCE = ("kalman-cv", "kalman-ca")


def grid_tasks(cfg: BenchmarkConfig, out: Path, todo: list[CellKey], progress: bool = False) -> list[Task]:
    """Trainings (not yet finished) first, the longest first (``TRAIN_COST``), then the first cell of each
    ``FIT_ONCE`` estimator, then every other cell still to compute, in plan order."""
    trainings: dict[str, Task] = {}
    cells, fits = [], {}  # fits: the first cell of each FIT_ONCE estimator, by (estimator, variant, fold)
    for key in todo:
        deps = []
        group = (key.estimator, key.variant, key.fold)
        fit_once = not key.neural and key.estimator in FIT_ONCE
        if fit_once and group in fits:
            deps.append(fits[group].id)
        for tk in _training_keys(key):
            tid = f"train:{tk.model_id}"
            finished = (out / "checkpoints" / tk.model_id / "train_result.json").is_file()
            if tid not in trainings and not finished:
                trainings[tid] = Task(tid, train_task, (cfg, str(out), asdict(tk), progress), kind="train")
            if tid in trainings:
                deps.append(tid)
        task = Task(f"cell:{key.id}", cell_task, (cfg, str(out), asdict(key)), deps=tuple(deps))
        if fit_once and group not in fits:
            fits[group] = task
        else:
            cells.append(task)
    first = sorted(trainings.values(), key=lambda t: -TRAIN_COST.get(t.args[2]["estimator"], 1.0))  # stable
    return first + list(fits.values()) + cells


def run_grid(
    cfg: BenchmarkConfig,
    out: Path | str,
    progress: bool = True,
    on_cell: Callable[[CellKey], None] | None = None,
    folds: dict[str, Split] | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    select: Callable[[CellKey], bool] | None = None,
) -> GridRun:
    """Compute every missing cell of ``cfg`` in ``out`` (finished cells and trainings are skipped); with
    ``select``, only the missing cells it accepts (``run_benchmark``'s classical part first).

    ``folds``: data already loaded (sent to the workers once); ``None``: every process loads ``cfg.data``
    itself (a remote cluster's workers read the data at that path, as mounted on them).
    ``on_cell(key)`` is called after each newly computed cell is on disk (tests raise in it: a kill).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    loaded = load_folds(cfg) if folds is None else folds
    check_config(out, cfg, data_fingerprint(loaded))
    cache = CellCache(out / "cells", cfg.profile)
    cells = plan(cfg, list(loaded))
    wanted = cells if select is None else [k for k in cells if select(k)]
    todo = [k for k in wanted if not cache.done(k)]
    run = GridRun(out=out, cells=cells)
    by_id = {f"cell:{k.id}": k for k in todo}

    def done(rec: TaskRecord) -> None:
        if rec.kind == "train" and rec.result.get("trained"):
            run.trained.append(rec.id.removeprefix("train:"))
        elif rec.kind == "cell":
            run.computed.append(by_id[rec.id].id)
            if on_cell is not None:
                on_cell(by_id[rec.id])

    # in-process the loaded folds are passed as they are; a remote cluster loads the data itself
    context = {"folds": loaded} if scheduler is None else None
    inline = scheduler is None and workers <= 1  # the trainer's own bar only when it runs here
    tasks = grid_tasks(cfg, out, todo, progress and inline)
    run.records = run_tasks(tasks, workers=workers, scheduler=scheduler, progress=progress, on_done=done,
                            context=context, cached=len(wanted) - len(todo))
    _log_records(out, run.records)
    run.elapsed_s = time.perf_counter() - t0
    return run


def _log_records(out: Path, records: list[TaskRecord]) -> None:
    """``out/tasks.json``: the latest record of every task that ran (worker, start, duration), for the
    report's per-worker timing table."""
    path = out / "tasks.json"
    have = json.loads(path.read_text()) if path.is_file() else {}
    for r in records:
        if r.status == "done":
            have[r.id] = r.to_dict()
    write_json(have, path)
