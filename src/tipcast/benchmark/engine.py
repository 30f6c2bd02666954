"""Run a benchmark's tasks (trainings and cells) in-process or on a Dask cluster, in dependency order.

Why Dask (``dask.distributed``) and not a hand-written pool: it already schedules a task graph across
processes and machines, reruns the tasks of a worker that dies, and lets a cluster started elsewhere
(``dask scheduler`` + ``dask worker``) take the same work; what is left here is the bookkeeping of a
benchmark: one record per task (worker, start, duration, status) and a progress bar.

A task is a plain function of plain arguments (importable at module level, so it pickles to a worker) that
writes its own output atomically and returns a small JSON-able dict. Tasks never depend on each other's
*return values*, only on their having finished (a cell reads the checkpoint its training wrote), so the
same plan runs identically in-process, on a ``LocalCluster`` or on a remote scheduler.
"""

from __future__ import annotations

import ctypes
import logging
import os
import socket
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from tqdm.auto import tqdm


@dataclass(frozen=True)
class Task:
    """One unit of work: ``fn(*args)``, run after every task in ``deps`` has finished."""

    id: str
    fn: Callable[..., dict[str, Any]]
    args: tuple = ()
    deps: tuple[str, ...] = ()
    kind: str = "cell"  # "train" | "cell": for the progress bar and the timing table


@dataclass
class TaskRecord:
    """What happened to one task (kept in the benchmark's records, shown in the report)."""

    id: str
    kind: str
    status: str = "pending"  # pending | done | failed | skipped
    worker: str = ""
    started: float = 0.0  # unix time, on the worker
    elapsed_s: float = 0.0  # inside the task function
    result: dict[str, Any] = field(default_factory=dict)
    error: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class TaskFailedError(RuntimeError):
    """A task raised; the message names it and carries the first line of its error."""


def current_worker() -> str:
    try:
        from distributed import get_worker  # only importable where dask is installed; always true here

        return str(get_worker().name)
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
_allocator_checked = False


def _undo_fixed_malloc_thresholds() -> None:
    """Give this process glibc's large-allocation behaviour back when a Dask nanny has fixed it.

    Why: the nanny starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536`` (to return memory to the OS).
    Setting any threshold switches off glibc's *dynamic* mmap threshold, so every array above 128 KiB is
    mmapped and unmapped again, page faults included: trainings ran 30 % slower in a worker than
    in-process (experiments/engine). The variable is read once at startup, so a remote ``dask worker``
    cannot be fixed from the client's side except here, in the task: raise the mmap threshold to glibc's
    maximum (32 MiB) and the trim threshold with it. Nothing changes where the variable is not set."""
    global _allocator_checked
    if _allocator_checked:
        return
    _allocator_checked = True
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(_M_MMAP_THRESHOLD, 32 << 20)
        libc.mallopt(_M_TRIM_THRESHOLD, 64 << 20)
    except (OSError, AttributeError):  # not glibc: nothing to undo
        pass


def _call(fn: Callable[..., dict[str, Any]], args: tuple, context: Any, *_deps: Any) -> dict[str, Any]:
    """Run one task on whichever process executes it; ``_deps`` only order it after its dependencies."""
    _undo_fixed_malloc_thresholds()
    t0, wall = time.perf_counter(), time.time()
    result = fn(*args) if context is None else fn(*args, context=context)
    return {"result": result or {}, "worker": current_worker(), "started": wall,
            "elapsed_s": time.perf_counter() - t0}


def _check_plan(tasks: Sequence[Task]) -> None:
    ids = [t.id for t in tasks]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"duplicate task ids: {dup[:5]}")
    seen: set[str] = set()
    for t in tasks:  # a plan lists dependencies first, so it is a valid order as it stands
        missing = [d for d in t.deps if d not in seen]
        if missing:
            raise ValueError(f"task {t.id} depends on {missing[0]}, which is not planned before it")
        seen.add(t.id)


def run_tasks(tasks: Sequence[Task], workers: int = 1, scheduler: str | None = None, progress: bool = True,
              on_done: Callable[[TaskRecord], None] | None = None, retries: int = 1,
              fail_fast: bool = True, context: Any = None, cached: int = 0) -> list[TaskRecord]:
    """Run ``tasks`` (listed dependencies first); return one record per task, in plan order.

    ``context``: one object every task function receives as ``context=`` (e.g. the loaded data), sent to
    each worker once instead of with every task; ``None``: the functions are called with their args only.
    ``cached``: cells already finished before this run (the progress bar starts there).

    ``workers=1`` and no ``scheduler``: in this process, in plan order, no cluster. ``workers=N``: a
    ``LocalCluster`` of N single-threaded worker processes. ``scheduler="tcp://HOST:PORT"``: an existing
    cluster. A task that raises is retried ``retries`` times (Dask also reruns the tasks of a worker that
    died), then counts as failed; with ``fail_fast`` the run stops there with ``TaskFailedError``.
    """
    tasks = list(tasks)
    _check_plan(tasks)
    records = {t.id: TaskRecord(t.id, t.kind) for t in tasks}
    bar = _Progress(tasks, progress, cached)
    try:
        if scheduler is None and workers <= 1:
            _run_inline(tasks, records, bar, on_done, fail_fast, context)
        else:
            _run_dask(tasks, records, bar, on_done, workers, scheduler, retries, fail_fast, context)
    finally:
        bar.close()
    return [records[t.id] for t in tasks]


def _finish(rec: TaskRecord, out: dict[str, Any], bar: _Progress,
            on_done: Callable[[TaskRecord], None] | None) -> None:
    rec.status, rec.result, rec.worker = "done", out["result"], out["worker"]
    rec.started, rec.elapsed_s = out["started"], out["elapsed_s"]
    bar.done(rec)
    if on_done is not None:
        on_done(rec)


def _fail(rec: TaskRecord, err: BaseException, bar: _Progress, fail_fast: bool) -> None:
    first = (str(err).strip().splitlines() or [type(err).__name__])[0]
    rec.status, rec.error = "failed", f"{type(err).__name__}: {first}"
    bar.failed(rec)
    if fail_fast:
        raise TaskFailedError(f"task {rec.id} failed: {rec.error}") from err


def _run_inline(tasks: Sequence[Task], records: dict[str, TaskRecord], bar: _Progress,
                on_done: Callable[[TaskRecord], None] | None, fail_fast: bool, context: Any) -> None:
    for t in tasks:
        rec = records[t.id]
        if any(records[d].status != "done" for d in t.deps):
            rec.status = "skipped"  # a dependency failed (only without fail_fast)
            continue
        bar.running(t)
        try:
            out = _call(t.fn, t.args, context)
        except Exception as e:  # noqa: BLE001 - recorded per task; re-raised by _fail under fail_fast
            _fail(rec, e, bar, fail_fast)
            continue
        _finish(rec, out, bar, on_done)


def local_cluster(workers: int) -> Any:
    """The engine's ``LocalCluster``: ``workers`` single-threaded worker processes, no dashboard."""
    import dask
    from distributed import LocalCluster

    # one thread per worker: the models run with torch.set_num_threads(1), so N workers use N cores. No
    # sampling profiler (it feeds the dashboard, which is off): it wakes every 10 ms to walk the task
    # thread's stack, a few per cent on per-tick Python loops.
    # Logs below CRITICAL silenced: a task's error reaches the client through its future (recorded, re-raised
    # under fail_fast), so what the workers log at ERROR is the teardown race (a heartbeat to the scheduler
    # that has just closed), which printed a traceback after a finished run.
    with dask.config.set({"distributed.worker.profile.enabled": False}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address=None, silence_logs=logging.CRITICAL)


def _run_dask(tasks: Sequence[Task], records: dict[str, TaskRecord], bar: _Progress,
              on_done: Callable[[TaskRecord], None] | None, workers: int, scheduler: str | None,
              retries: int, fail_fast: bool, context: Any) -> None:
    from distributed import Client, as_completed  # heavy: only when a cluster is asked for

    cluster = None
    if scheduler is None:
        # one thread per worker: the models run with torch.set_num_threads(1), so N workers use N cores
        cluster = local_cluster(workers)
    client = Client(cluster if cluster is not None else scheduler)
    try:
        futures, by_key = {}, {}
        ctx = None if context is None else client.scatter(context, broadcast=True)
        for i, t in enumerate(tasks):
            deps = [futures[d] for d in t.deps]
            # plan order as priority: the workers take tasks as the plan lists them (a model's cells one
            # after another, so a worker's cached fitted estimator serves them), not in Dask's own order
            f = client.submit(_call, t.fn, t.args, ctx, *deps, key=f"tipcast-{t.id}", pure=False,
                              retries=retries, priority=len(tasks) - i)
            futures[t.id], by_key[f.key] = f, t.id
        bar.set_cluster(client)
        for f in as_completed(list(futures.values())):
            rec = records[by_key[f.key]]
            try:
                out = f.result()
            except Exception as e:  # noqa: BLE001 - recorded per task; re-raised by _fail under fail_fast
                _fail(rec, e, bar, fail_fast)
                continue
            _finish(rec, out, bar, on_done)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


class _Progress:
    """A bar over cells (trainings shown as they run): done / running / failed."""

    def __init__(self, tasks: Sequence[Task], enabled: bool, cached: int = 0) -> None:
        n_cells = sum(t.kind == "cell" for t in tasks)
        self.n_train = sum(t.kind == "train" for t in tasks)
        self.bar = tqdm(total=cached + n_cells, initial=cached, desc="benchmark", unit="cell",
                        disable=not enabled, dynamic_ncols=True)
        self.trained = self.failures = 0
        self.client = None
        self.current = ""

    def set_cluster(self, client: Any) -> None:
        self.client = client
        self._postfix()

    def running(self, task: Task) -> None:
        self.current = task.id
        self._postfix()

    def done(self, rec: TaskRecord) -> None:
        if rec.kind == "cell":
            self.bar.update(1)
        else:
            self.trained += 1
        self._postfix()

    def failed(self, rec: TaskRecord) -> None:
        self.failures += 1
        self._postfix()

    def _postfix(self) -> None:
        if self.bar.disable:
            return
        running = (sum(len(v) for v in self.client.processing().values()) if self.client is not None
                   else int(bool(self.current)))
        parts = [f"running {running}", f"failed {self.failures}"]
        if self.n_train:
            parts.append(f"trained {self.trained}/{self.n_train}")
        if self.client is None and self.current:
            parts.append(self.current)
        self.bar.set_postfix_str(", ".join(parts))

    def close(self) -> None:
        self.bar.close()


def worker_table(records: Sequence[TaskRecord]) -> list[dict[str, Any]]:
    """Per worker: tasks run, trainings, cells, busy seconds — for the report's timing table."""
    rows: dict[str, dict[str, Any]] = {}
    for r in records:
        if r.status != "done":
            continue
        row = rows.setdefault(r.worker, {"worker": r.worker, "tasks": 0, "trainings": 0, "cells": 0,
                                         "busy_s": 0.0})
        row["tasks"] += 1
        row["trainings" if r.kind == "train" else "cells"] += 1
        row["busy_s"] += r.elapsed_s
    return sorted(rows.values(), key=lambda x: x["worker"])
