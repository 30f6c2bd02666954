"""``run_benchmark``: the grid (train + score every missing cell), then the report. What the CLI calls.

A run that reports as it goes (``announce``, the CLI's ``tipcast benchmark`` / ``make run``) computes the
classical estimators' cells first and shows their table within a minute or two, with an estimate of how
long the neural part (every training, then its cells) will take; the cells are the same either way.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tipcast.benchmark.grid import BenchmarkConfig, CellCache, CellKey, load_folds, plan
from tipcast.benchmark.profiles import REFERENCE_S
from tipcast.benchmark.report import classical_table, write_report
from tipcast.benchmark.schedule import GridRun, grid_tasks, run_grid
from tipcast.io import run_lock, write_json
from tipcast.kinematics.splits import Split


def code_version() -> str:
    """``git describe --always --dirty`` of the source tree, or "unknown" outside a git checkout.

    Logged per invocation: the config guard covers profile and data, not code, so a run resumed after a
    code change says so in runs.json.
    """
    import subprocess

    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def run_benchmark(
    cfg: BenchmarkConfig,
    out: Path | str,
    progress: bool = True,
    command: str = "",
    on_cell: Callable[[CellKey], None] | None = None,
    folds: dict[str, Split] | None = None,
    report_only: bool = False,
    workers: int = 1,
    scheduler: str | None = None,
    announce: Callable[[str], None] | None = None,
) -> tuple[GridRun | None, Path]:
    """Compute the missing cells of ``cfg`` in ``out`` (unless ``report_only``) and write ``out/report.md``.

    ``announce(text)``: the classical cells are computed first and their table (and how long the rest is
    expected to take) is passed to it before any training starts.

    A computing run holds ``out/.lock`` (``tipcast.io.run_lock``): a second run on the same folder is refused
    with the first one's pid. ``workers``/``scheduler``: where the tasks run (``tipcast.benchmark.engine``).
    Each invocation's wall-clock per stage (data, grid, report) is appended to ``out/runs.json``.
    """
    out = Path(out)
    if report_only:  # a re-rendering is not a run: it takes no lock and runs.json lists only computing runs
        return None, write_report(cfg, out, load_folds(cfg) if folds is None else folds, command=command)
    with run_lock(out):
        return _run(cfg, out, progress, command, on_cell, folds, workers, scheduler, announce)


def _classical_first(cfg: BenchmarkConfig, out: Path, folds: dict[str, Split], t0: float, **grid: Any
                     ) -> tuple[GridRun, str]:
    """The classical cells' grid run, and the text that shows their table and what is left."""
    first = run_grid(cfg, out, folds=folds, select=lambda k: not k.neural, **grid)
    took = time.perf_counter() - t0
    cache = CellCache(out / "cells", cfg.profile)
    planned = plan(cfg, list(folds))
    todo = [k for k in planned if not cache.done(k)]
    trainings = sum(t.kind == "train" for t in grid_tasks(cfg, out, todo))
    table = classical_table(cfg, out, folds)
    text = [f"Classical estimators after {took:.0f} s — {table.title}:", "", table.markdown(), ""]
    if todo:
        left = len(todo) / max(1, sum(k.neural for k in planned))
        pace = took if first.computed else None  # all cached: nothing to measure this machine's pace on
        text.append(f"Next: {trainings} training(s), then {len(todo)} cell(s){eta(cfg, pace, left)}.")
    return first, "\n".join(text)


def eta(cfg: BenchmarkConfig, classical_s: float | None, left: float = 1.0) -> str:
    """", about N min (...)": the profile's reference run (``profiles.REFERENCE_S``), its rest scaled by how
    long this run's classical part took against the reference's (``None``: unscaled) and by the share
    ``left`` of the neural cells still to compute; "" for a profile or data without a reference."""
    ref = REFERENCE_S.get(cfg.profile.name)
    if ref is None or cfg.data is not None or cfg.louo:
        return ""
    ref_classical, ref_rest = ref
    # clipped: a classical part slowed by one hiccup must not promise hours, nor a quick one seconds
    scale = 1.0 if classical_s is None else min(max(classical_s / ref_classical, 0.25), 4.0)
    how = "at this run's pace on the classical part" if classical_s is not None else "unscaled"
    return (f": about {ref_rest * scale * left / 60:.0f} min (a reference run's {ref_rest / 60:.0f} min, "
            f"{how})")


def _run(cfg: BenchmarkConfig, out: Path, progress: bool, command: str,
         on_cell: Callable[[CellKey], None] | None, folds: dict[str, Split] | None, workers: int,
         scheduler: str | None, announce: Callable[[str], None] | None) -> tuple[GridRun, Path]:
    t0 = time.perf_counter()
    folds = load_folds(cfg) if folds is None else folds
    t_data = time.perf_counter() - t0
    grid = dict(progress=progress, on_cell=on_cell, workers=workers, scheduler=scheduler)
    first = None
    if announce is not None and cfg.profile.classical and cfg.profile.neural:
        first, text = _classical_first(cfg, out, folds, t0, **grid)
        announce(text)
    run = run_grid(cfg, out, folds=folds, **grid)
    if first is not None:  # one run, as runs.json and the report's timing tables count it
        run.computed[:0], run.trained[:0], run.records[:0] = first.computed, first.trained, first.records
        run.elapsed_s += first.elapsed_s
    log = out / "runs.json"
    runs = json.loads(log.read_text()) if log.is_file() else []
    started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(time.time() - (time.perf_counter() - t0)))
    runs.append(
        {
            "started": started,
            "command": command,
            "code": code_version(),
            "data_s": t_data,
            "grid_s": run.elapsed_s,
            "report_s": None,
            "cells_computed": len(run.computed),
            "models_trained": run.trained,
            "workers": scheduler or workers,
        }
    )
    out.mkdir(parents=True, exist_ok=True)
    write_json(runs, log)
    t1 = time.perf_counter()
    path = write_report(cfg, out, folds, command=command)
    runs[-1]["report_s"] = time.perf_counter() - t1
    runs[-1]["total_s"] = time.perf_counter() - t0
    write_json(runs, log)
    return run, path
