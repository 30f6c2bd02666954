"""The task engine: dependency order, the same records in-process and on a LocalCluster, failures named,
a task whose worker dies is rerun elsewhere."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import cloudpickle
import pytest

from tipcast.benchmark.engine import Task, TaskFailedError, run_tasks, worker_table

# the toy task functions below live in this test module, which the workers cannot import: send them by value
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def _produce(path: str, value: int) -> dict:
    Path(path).write_text(json.dumps(value))
    return {"value": value}


def _consume(src: str, dst: str) -> dict:
    v = json.loads(Path(src).read_text())  # fails if the dependency has not run first
    Path(dst).write_text(json.dumps(v * 10))
    return {"value": v * 10}


def _boom() -> dict:
    raise ValueError("bad cell\nsecond line")


def _die_once(marker: str) -> dict:
    if not Path(marker).exists():
        Path(marker).write_text("died")
        os._exit(1)  # the worker process dies mid-task, like kill -9
    return {"survived": True}


def _plan(tmp: Path) -> list[Task]:
    tasks = []
    for i in range(3):
        a, b = str(tmp / f"a{i}"), str(tmp / f"b{i}")
        tasks.append(Task(f"train{i}", _produce, (a, i), kind="train"))
        tasks.append(Task(f"cell{i}", _consume, (a, b), deps=(f"train{i}",)))
    return tasks


def test_inline_runs_in_plan_order_and_records_every_task(tmp_path) -> None:
    recs = run_tasks(_plan(tmp_path), workers=1, progress=False)
    assert [r.status for r in recs] == ["done"] * 6
    assert [r.result["value"] for r in recs if r.kind == "cell"] == [0, 10, 20]
    assert worker_table(recs)[0]["tasks"] == 6 and worker_table(recs)[0]["trainings"] == 3


@pytest.mark.slow
def test_local_cluster_gives_the_same_results_and_reruns_a_dead_workers_task(tmp_path) -> None:
    (tmp_path / "inline").mkdir()
    (tmp_path / "dask").mkdir()
    inline = run_tasks(_plan(tmp_path / "inline"), workers=1, progress=False)
    tasks = _plan(tmp_path / "dask") + [Task("fragile", _die_once, (str(tmp_path / "marker"),))]
    dask = run_tasks(tasks, workers=2, progress=False, retries=1)
    assert [(r.id, r.result) for r in dask[:6]] == [(r.id, r.result) for r in inline]
    assert dask[-1].status == "done" and dask[-1].result == {"survived": True}
    for i in range(3):
        assert (tmp_path / "dask" / f"b{i}").read_text() == (tmp_path / "inline" / f"b{i}").read_text()
    assert {r.worker for r in dask} and all(r.elapsed_s >= 0 for r in dask)


def test_a_failing_task_is_named_with_its_first_error_line(tmp_path) -> None:
    tasks = [Task("ok", _produce, (str(tmp_path / "x"), 1)), Task("bad", _boom)]
    with pytest.raises(TaskFailedError, match="task bad failed: ValueError: bad cell$"):
        run_tasks(tasks, progress=False)
    recs = run_tasks(tasks + [Task("after", _consume, (str(tmp_path / "x"), str(tmp_path / "y")),
                                   deps=("bad",))], progress=False, fail_fast=False)
    assert [r.status for r in recs] == ["done", "failed", "skipped"]


def test_a_plan_must_list_dependencies_first() -> None:
    with pytest.raises(ValueError, match="depends on later"):
        run_tasks([Task("a", _boom, deps=("later",)), Task("later", _boom)], progress=False)
