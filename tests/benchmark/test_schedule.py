"""The benchmark on the task engine: the same cells and checkpoints in-process, on 2 Dask workers and after a
resume; a second run on the same folder is refused; a training killed with -9 resumes to the same weights."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from tipcast.benchmark.grid import BenchmarkConfig, plan
from tipcast.benchmark.run import run_benchmark
from tipcast.benchmark.schedule import grid_tasks, run_grid
from tipcast.io import LockHeldError, run_lock

from .helpers import TINY_TRAIN, micro_folds, micro_profile

REPO = Path(__file__).resolve().parents[2]


def _strip_timing(x):
    if isinstance(x, dict):
        return {k: _strip_timing(v) for k, v in x.items() if k not in ("elapsed_s", "steps_per_s", "started")}
    if isinstance(x, list):
        return [_strip_timing(v) for v in x]
    return x


def _cells(out: Path) -> dict[str, dict]:
    return {p.name: _strip_timing(json.loads(p.read_text())) for p in sorted((out / "cells").glob("*.json"))}


def _weights(out: Path) -> dict[str, dict[str, torch.Tensor]]:
    return {f"{p.parent.name}/{p.name}": torch.load(p, weights_only=True)["model_state"]
            for p in sorted((out / "checkpoints").glob("*/*.pt"))}


def _same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        a[k].keys() == b[k].keys() and all(torch.equal(a[k][n], b[k][n]) for n in a[k]) for k in a)


@pytest.fixture(scope="module")
def folds():
    return micro_folds()


def _small():
    # one classical and one neural model, both conditions: 4 cells and 1 training
    return BenchmarkConfig(micro_profile(classical=("damped-velocity",), neural=("informer",), ablations=()))


@pytest.fixture(scope="module")
def reference(tmp_path_factory, folds):
    out = tmp_path_factory.mktemp("ref")
    run_grid(_small(), out, progress=False, folds=folds)
    return out


@pytest.mark.slow
def test_two_dask_workers_and_a_resume_give_identical_cells_and_checkpoints(tmp_path, folds, reference):
    cfg = _small()
    two = run_grid(cfg, tmp_path / "two", progress=False, folds=folds, workers=2)
    assert {r.worker for r in two.records} - {""}, "the records name the workers"
    assert len({r.worker for r in two.records}) == 2, "both workers ran tasks"
    assert _cells(tmp_path / "two") == _cells(reference)
    assert _same_weights(_weights(tmp_path / "two"), _weights(reference))

    def kill_after_two(key, n=[0]):  # noqa: B006 - a counter across calls
        n[0] += 1
        if n[0] == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_grid(cfg, tmp_path / "resumed", progress=False, folds=folds, on_cell=kill_after_two)
    again = run_grid(cfg, tmp_path / "resumed", progress=False, folds=folds)
    assert again.computed and len(again.computed) < len(again.cells)
    assert _cells(tmp_path / "resumed") == _cells(reference)
    assert _same_weights(_weights(tmp_path / "resumed"), _weights(reference))
    tasks = json.loads((tmp_path / "two" / "tasks.json").read_text())
    assert all(t["worker"] and t["elapsed_s"] >= 0 for t in tasks.values())


def test_a_second_run_on_the_same_folder_is_refused_naming_the_first(tmp_path, folds) -> None:
    cfg = BenchmarkConfig(micro_profile())
    with run_lock(tmp_path):
        t0 = time.perf_counter()
        with pytest.raises(LockHeldError, match=f"pid {os.getpid()}"):
            run_benchmark(cfg, tmp_path, progress=False, folds=folds)
        assert time.perf_counter() - t0 < 2.0, "refused at once, before any work"
    assert not (tmp_path / "cells").exists()


_KILL_SCRIPT = """
import sys
from tipcast.benchmark.grid import BenchmarkConfig, plan
from tipcast.benchmark.run import run_benchmark
from tests.benchmark.helpers import micro_folds, micro_profile, TINY_TRAIN
train = dict(TINY_TRAIN, max_steps=40, eval_every=4)
cfg = BenchmarkConfig(micro_profile(classical=(), neural=("lstm",), ablations=(), train=train))
run_benchmark(cfg, sys.argv[1], progress=False, folds=micro_folds())
"""


@pytest.mark.slow
def test_a_training_killed_with_sigkill_resumes_to_identical_weights(tmp_path) -> None:
    env = {**os.environ, "PYTHONPATH": f"{REPO / 'src'}{os.pathsep}{REPO}"}
    ref = tmp_path / "ref"
    subprocess.run([sys.executable, "-c", _KILL_SCRIPT, str(ref)], check=True, env=env, cwd=REPO, timeout=300)
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", _KILL_SCRIPT, str(run)], env=env, cwd=REPO)
    ck = run / "checkpoints" / "lstm.base.s0.protocol"
    deadline = time.time() + 120
    while not (ck / "last.pt").is_file() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert (ck / "last.pt").is_file() and not (ck / "train_result.json").is_file(), "killed mid-training"
    step_at_kill = torch.load(ck / "last.pt", weights_only=True)["step"]
    assert 0 < step_at_kill < 40
    # the dead run's lock is stale: the rerun takes it over and resumes the training
    subprocess.run([sys.executable, "-c", _KILL_SCRIPT, str(run)], check=True, env=env, cwd=REPO, timeout=300)
    assert _same_weights(_weights(run), _weights(ref))
    assert _cells(run) == _cells(ref)
    assert TINY_TRAIN["num_threads"] == 1


def test_trainings_are_planned_longest_first_and_before_every_cell(tmp_path, folds) -> None:
    neural = ("lstm", "transformer", "informer")
    cfg = BenchmarkConfig(micro_profile(classical=("damped-velocity",), neural=neural, ablations=()))
    keys = plan(cfg, list(folds))
    tasks = grid_tasks(cfg, tmp_path, keys)
    kinds = [t.kind for t in tasks]
    assert kinds == sorted(kinds, key=lambda k: k != "train")  # every training before every cell
    order = [t.args[2]["estimator"] for t in tasks if t.kind == "train"]
    assert order == ["transformer", "informer", "lstm"]
    # cells keep the plan's order
    assert [t.id for t in tasks if t.kind == "cell"] == [f"cell:{k.id}" for k in keys]


def test_a_costly_fit_starts_first_and_its_cells_follow_its_first_cell(tmp_path, folds) -> None:
    cfg = BenchmarkConfig(micro_profile(classical=("hold-last", "kalman-cv"), neural=(), ablations=()))
    keys = plan(cfg, list(folds))
    tasks = grid_tasks(cfg, tmp_path, keys)
    first = "cell:" + next(k.id for k in keys if k.estimator == "kalman-cv")
    assert tasks[0].id == first and tasks[0].deps == ()
    rest = {t.id: t.deps for t in tasks[1:]}
    assert all(deps == (first,) for tid, deps in rest.items() if "kalman-cv" in tid)
    assert all(deps == () for tid, deps in rest.items() if "hold-last" in tid)
    assert sorted(t.id for t in tasks) == sorted(f"cell:{k.id}" for k in keys)  # every cell, once

