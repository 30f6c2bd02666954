"""The benchmark engine on real processes: a separately started Dask cluster, scaling, and Dask's overhead.

    python -m experiments engine cluster [--out runs/engine]  # dask scheduler + 2 dask workers
    python -m experiments engine scaling [--out runs/engine] [--no-overhead]  # 1 vs 2 workers
    python -m experiments engine worker [--out runs/engine]   # per-task time in a Dask worker
    python -m experiments engine gaps --out runs/full         # the engine's cost in a real run
    python -m experiments engine --tiny                       # ``gaps`` on the committed docs/results/full

``cluster``: starts ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1 (1 thread each), runs a
small profile on built-in synthetic data against ``--scheduler tcp://127.0.0.1:PORT`` and in-process, and
checks that every cell (less timing fields) and every checkpoint's weights are the same.
``worker``: a small grid in-process and on a LocalCluster of one worker: the per-task time (a task must not
run slower inside a worker).
``scaling``: the ``medium`` profile with ``--workers 1`` (in-process), ``--workers 1`` on a LocalCluster (the
same serial work through Dask: the difference is Dask's overhead) and ``--workers 2``; prints wall-clock,
speed-up, overhead per task relative to the mean task time, and whether the cells are identical.
``gaps``: from a finished benchmark directory's ``tasks.json`` (worker, start and duration of every task), per
worker the gap from the end of each task to the start of its next one — the engine's cost per task
(scheduling, sending the arguments and the result) plus any wait for a training a cell depends on.
Traffic stays on 127.0.0.1; every process is stopped at the end.
"""

from __future__ import annotations

import argparse
import json
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from tipcast.benchmark.engine import local_cluster
from tipcast.benchmark.grid import BenchmarkConfig
from tipcast.benchmark.profiles import MEDIUM, QUICK
from tipcast.benchmark.schedule import run_grid

BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _strip(x):
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in ("elapsed_s", "steps_per_s")}
    return [_strip(v) for v in x] if isinstance(x, list) else x


def same_results(a: Path, b: Path) -> tuple[bool, int]:
    """(cells and checkpoint weights identical, number of cells compared)."""
    ca = {p.name: _strip(json.loads(p.read_text())) for p in sorted((a / "cells").glob("*.json"))}
    cb = {p.name: _strip(json.loads(p.read_text())) for p in sorted((b / "cells").glob("*.json"))}
    same = ca == cb
    for p in sorted((a / "checkpoints").glob("*/*.pt")):
        wa = torch.load(p, weights_only=True)["model_state"]
        wb = torch.load(b / p.relative_to(a), weights_only=True)["model_state"]
        same &= all(torch.equal(wa[k], wb[k]) for k in wa)
    return same, len(ca)


def _fresh(path: Path) -> Path:
    shutil.rmtree(path, ignore_errors=True)
    return path


def cluster(out: Path) -> None:
    prof = replace(QUICK, name="cluster-check", classical=("hold-last", "damped-velocity", "kalman-cv"),
                   neural=("lstm", "informer"), conditions=("c3", "c6", "b2"), ablations=(),
                   train={**QUICK.train, "max_steps": 60})
    cfg = BenchmarkConfig(prof)
    port = _free_port()
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], stderr=subprocess.DEVNULL)]
    try:
        time.sleep(3)
        for _ in range(2):
            procs.append(subprocess.Popen([str(BIN / "dask"), "worker", f"tcp://127.0.0.1:{port}",
                                           "--nthreads", "1", "--no-dashboard"], stderr=subprocess.DEVNULL))
        time.sleep(5)
        t0 = time.perf_counter()
        run = run_grid(cfg, _fresh(out / "cluster"), scheduler=f"tcp://127.0.0.1:{port}")
        t_cluster = time.perf_counter() - t0
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            p.wait(timeout=30)
    t0 = time.perf_counter()
    run_grid(cfg, _fresh(out / "inline"), workers=1)
    t_inline = time.perf_counter() - t0
    same, n = same_results(out / "cluster", out / "inline")
    workers = sorted({r.worker for r in run.records})
    print(f"separate scheduler + 2 dask workers: {len(run.records)} tasks on {workers} in {t_cluster:.1f} s; "
          f"in-process: {t_inline:.1f} s; {n} cells and every checkpoint identical: {same}")


def scaling(out: Path, overhead_run: bool = True) -> None:
    cfg = BenchmarkConfig(MEDIUM)
    times, records = {}, {}
    runs = [("in-process", {"workers": 1}), ("dask-1", {"workers": 1, "scheduler": None}),
            ("dask-2", {"workers": 2})]
    for label, kw in (runs if overhead_run else [runs[0], runs[2]]):
        folder = _fresh(out / label)
        t0 = time.perf_counter()
        if label == "dask-1":
            # a LocalCluster of one worker, as the engine starts it: the same serial work, through Dask
            with local_cluster(1) as lc:
                run = run_grid(cfg, folder, scheduler=lc.scheduler_address, progress=False)
        else:
            run = run_grid(cfg, folder, progress=False, **kw)
        times[label], records[label] = time.perf_counter() - t0, run.records
        busy = sum(r.elapsed_s for r in run.records)
        kinds = {k: [r.elapsed_s for r in run.records if r.kind == k] for k in ("train", "cell")}
        print(f"{label}: {times[label]:.1f} s wall, {len(run.records)} tasks, busy {busy:.1f} s "
              f"(trainings {sum(kinds['train']):.1f} s, cells {sum(kinds['cell']):.1f} s)", flush=True)
    n = len(records["in-process"])
    busy = {k: sum(r.elapsed_s for r in v) for k, v in records.items()}
    same2, cells = same_results(out / "in-process", out / "dask-2")
    print(f"speed-up with --workers 2: {times['in-process'] / times['dask-2']:.2f}x "
          f"({times['in-process']:.0f} s -> {times['dask-2']:.0f} s); {cells} cells identical: {same2}")
    if not overhead_run:
        return
    # Dask's own overhead: the wall time around the tasks that is not in them, beyond in-process's own
    idle = {k: times[k] - busy[k] for k in times}
    overhead = (idle["dask-1"] - idle["in-process"]) / n
    same1, _ = same_results(out / "in-process", out / "dask-1")
    print(f"medium profile: {n} tasks ({cells} cells), mean task {busy['in-process'] / n:.2f} s in-process, "
          f"{busy['dask-1'] / n:.2f} s in one Dask worker")
    print(f"Dask overhead per task (wall outside the tasks, LocalCluster of 1 worker minus in-process): "
          f"{overhead * 1e3:.0f} ms = {100 * overhead / (busy['in-process'] / n):.2f} % of the mean task")
    print(f"identical cells and weights: 1 Dask worker {same1}")


def worker(out: Path) -> None:
    """The same small grid in-process and on the engine's LocalCluster of one worker: per-task time."""
    prof = replace(QUICK, name="worker-check", classical=("hold-last", "damped-velocity", "kalman-cv"),
                   neural=("informer",), conditions=("c3", "c6", "b2"), ablations=(),
                   train={**QUICK.train, "max_steps": 60})
    cfg = BenchmarkConfig(prof)
    for label in ("in-process", "dask-worker"):
        folder = _fresh(out / label)
        t0 = time.perf_counter()
        if label == "in-process":
            run = run_grid(cfg, folder, progress=False, workers=1)
        else:
            with local_cluster(1) as lc:
                run = run_grid(cfg, folder, scheduler=lc.scheduler_address, progress=False)
        wall = time.perf_counter() - t0
        tr = sum(r.elapsed_s for r in run.records if r.kind == "train")
        ce = sum(r.elapsed_s for r in run.records if r.kind == "cell")
        print(f"{label}: wall {wall:.1f} s; trainings {tr:.1f} s; cells {ce:.1f} s", flush=True)


def gaps(out: Path) -> None:
    """Per worker: tasks, busy s, the gaps between consecutive tasks (median, p90, sum) relative to busy."""
    records = json.loads((out / "tasks.json").read_text()).values()
    by_worker: dict[str, list[dict]] = {}
    for r in records:
        by_worker.setdefault(r["worker"], []).append(r)
    all_gaps, all_busy = [], 0.0
    for w, rs in sorted(by_worker.items()):
        rs.sort(key=lambda r: r["started"])
        busy = sum(r["elapsed_s"] for r in rs)
        ends = [r["started"] + r["elapsed_s"] for r in rs[:-1]]
        g = np.array([b["started"] - e for e, b in zip(ends, rs[1:], strict=True)])
        cells = np.array([r["elapsed_s"] for r in rs if r["kind"] == "cell"])
        all_gaps += list(g)
        all_busy += busy
        print(f"{w}: {len(rs)} tasks, busy {busy:.1f} s; gap between tasks median "
              f"{1e3 * np.median(g):.1f} ms, p90 {1e3 * np.quantile(g, 0.9):.1f} ms, max {np.max(g):.2f} s, "
              f"sum {g.sum():.1f} s "
              f"= {100 * g.sum() / busy:.2f} % of busy; median cell {np.median(cells):.2f} s "
              f"(median gap = {100 * np.median(g) / np.median(cells):.2f} % of it)")
    g = np.array(all_gaps)
    print(f"all workers: {len(g)} gaps, sum {g.sum():.1f} s = {100 * g.sum() / all_busy:.2f} % of "
          f"{all_busy:.0f} s busy")


FULL = Path(__file__).resolve().parents[2] / "docs" / "results" / "full"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", nargs="?", choices=("cluster", "scaling", "worker", "gaps"))
    ap.add_argument("--out", type=Path, default=Path("runs/engine"))
    ap.add_argument("--no-overhead", action="store_true", help="scaling: skip the LocalCluster-of-1 run")
    ap.add_argument("--tiny", action="store_true", help="`gaps` on the committed full run (no cluster)")
    args = ap.parse_args(argv)
    if args.tiny:
        args.what, args.out = "gaps", FULL
    if args.what is None:
        ap.error("say what to check: cluster, scaling, worker or gaps (or --tiny)")
    torch.set_num_threads(1)
    if args.what == "scaling":
        scaling(args.out, overhead_run=not args.no_overhead)
    else:
        {"cluster": cluster, "worker": worker, "gaps": gaps}[args.what](args.out)


if __name__ == "__main__":
    main()
