"""``run_benchmark``: the grid (train + score every missing cell), then the report. What the CLI calls."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from tipcast.benchmark.grid import BenchmarkConfig, CellKey, load_folds
from tipcast.benchmark.report import write_report
from tipcast.benchmark.schedule import GridRun, run_grid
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
) -> tuple[GridRun | None, Path]:
    """Compute the missing cells of ``cfg`` in ``out`` (unless ``report_only``) and write ``out/report.md``.

    A computing run holds ``out/.lock`` (``tipcast.io.run_lock``): a second run on the same folder is refused
    with the first one's pid. ``workers``/``scheduler``: where the tasks run (``tipcast.benchmark.engine``).
    Each invocation's wall-clock per stage (data, grid, report) is appended to ``out/runs.json``.
    """
    out = Path(out)
    if report_only:  # a re-rendering is not a run: it takes no lock and runs.json lists only computing runs
        return None, write_report(cfg, out, load_folds(cfg) if folds is None else folds, command=command)
    with run_lock(out):
        return _run(cfg, out, progress, command, on_cell, folds, workers, scheduler)


def _run(cfg: BenchmarkConfig, out: Path, progress: bool, command: str,
         on_cell: Callable[[CellKey], None] | None, folds: dict[str, Split] | None, workers: int,
         scheduler: str | None) -> tuple[GridRun, Path]:
    t0 = time.perf_counter()
    folds = load_folds(cfg) if folds is None else folds
    t_data = time.perf_counter() - t0
    run = run_grid(cfg, out, progress=progress, on_cell=on_cell, folds=folds, workers=workers,
                   scheduler=scheduler)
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
