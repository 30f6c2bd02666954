"""Every bad command line is one ``error:`` line on stderr, exit code 2, no traceback (issue 10, item 5);
a run that cannot go on is one line and exit code 1; ``TIPCAST_DEBUG=1`` lets the exception through.

Table-driven: each case is (command line, words the line must contain). ``{tmp}`` is the test's tmp_path,
holding the bad files the ``files`` fixture writes. The cases fail before any data is loaded or any model
is trained (checked options first), so the table runs in seconds.
"""

from __future__ import annotations

import os
import pickle
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from tipcast.cli.errors import FAILURE, USAGE, classify
from tipcast.cli.main import app
from tipcast.estimators.base import NotFittedError
from tipcast.io import LockHeldError
from tipcast.neural.checkpoint import CheckpointError

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[2]
CHECKPOINT = REPO / "tests" / "data" / "checkpoints" / "informer" / "best.pt"
MISSING = "/nonexistent/jigsaws"


class _Evil:
    def __reduce__(self):  # a pickle that would run a command if loaded without weights_only
        return (os.system, ("echo pwned",))


@pytest.fixture
def files(tmp_path: Path) -> Path:
    (tmp_path / "short.key").write_bytes(b"short")
    (tmp_path / "empty.pt").write_bytes(b"")
    (tmp_path / "random.pt").write_bytes(bytes(range(256)) * 8)
    good = CHECKPOINT.read_bytes()
    (tmp_path / "truncated.pt").write_bytes(good[: len(good) // 2])
    (tmp_path / "evil.pt").write_bytes(pickle.dumps(_Evil()))
    (tmp_path / "bad.toml").write_text("lr = -1.0\n")
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00garbage")
    return tmp_path


EMPTY_CK = ("{tmp}/empty.pt", "empty file")
RANDOM_CK = ("{tmp}/random.pt", "not a tipcast checkpoint")
TRUNCATED_CK = ("{tmp}/truncated.pt", "truncated or corrupt")
EVIL_CK = ("{tmp}/evil.pt", "weights-only loader refused it")

CASES = [
    # evaluate
    (["evaluate", "--data", MISSING], ["--data", MISSING, "not found"]),
    (["evaluate", "--estimators", "hold-last,nope"], ["--estimators", "unknown estimator 'nope'"]),
    (["evaluate", "--conditions", "c1,c99"], ["--conditions", "unknown condition 'c99'"]),
    (["evaluate", "--conditions", "loss gemodel; loss 5%"], ["--conditions", "loss gemodel"]),
    (["evaluate", "--traces", "0"], ["--traces", "greater than or equal to 1"]),
    (["evaluate", "--traces", "-3"], ["--traces"]),
    (["evaluate", "--estimators", ""], ["--estimators", "empty list"]),
    (["evaluate", "--estimators", " , "], ["--estimators", "empty list"]),
    (["evaluate", "--conditions", ""], ["--conditions", "empty list"]),
    (["evaluate", "--checkpoint", "{tmp}/missing.pt"], ["{tmp}/missing.pt", "no checkpoint"]),
    *[(["evaluate", "--checkpoint", path], [path, what]) for path, what in (EMPTY_CK, RANDOM_CK, TRUNCATED_CK,
                                                                         EVIL_CK)],
    (["evaluate", "--bogus"], ["No such option", "--bogus"]),
    # demo
    (["demo", "--netem", "loss gemodel"], ["--netem", "loss gemodel"]),
    (["demo", "--netem", ""], ["--netem", "empty"]),
    (["demo", "--condition", "c99"], ["--condition", "unknown condition 'c99'"]),
    (["demo", "--key", "{tmp}/missing.key"], ["--key", "{tmp}/missing.key"]),
    (["demo", "--key", "{tmp}/short.key"], ["--key", "{tmp}/short.key", "need at least 16"]),
    (["demo", "--port", "99999"], ["--port", "less than or equal to 65535"]),
    (["demo", "--port", "-1"], ["--port"]),
    (["demo", "--seconds", "0"], ["--seconds", "must be > 0"]),
    (["demo", "--seconds", "-1"], ["--seconds", "must be > 0"]),
    (["demo", "--garbage-rate", "-5"], ["--garbage-rate"]),
    (["demo", "--estimator", "nope"], ["--estimator", "unknown estimator 'nope'"]),
    (["demo", "--backend", "tflite"], ["--backend", "unknown backend 'tflite'"]),
    (["demo", "--estimator", "linear", "--checkpoint", "{tmp}/random.pt"], ["--estimator or --checkpoint"]),
    (["demo", "--insecure", "--key", "{tmp}/short.key"], ["--key or --insecure"]),
    (["demo", "--data", MISSING], [MISSING, "not found"]),
    # simulate
    (["simulate", "--netem", ""], ["--netem", "is empty"]),
    (["simulate", "--condition", "c1", "--steps", "0"], ["--steps"]),
    (["simulate", "--condition", "c1", "--plot", "{tmp}/x.png", "--data", MISSING], ["--data", MISSING]),
    # train
    (["train", "--out", "{tmp}/run", "--data", MISSING], ["--data", MISSING]),
    (["train", "--out", "{tmp}/run", "--config", "{tmp}/bad.toml"], ["{tmp}/bad.toml", "lr"]),
    (["train", "--out", "{tmp}/run", "--config", "{tmp}/binary.toml"], ["{tmp}/binary.toml", "cannot read"]),
    (["train", "--out", "{tmp}/run", "--config", "{tmp}/missing.toml"], ["{tmp}/missing.toml"]),
    (["train", "--out", "{tmp}/run", "--model", "bert"], ["--model", "unknown model 'bert'"]),
    (["train", "--out", "{tmp}/run", "--max-minutes", "0"], ["max_minutes"]),
    (["train", "--out", "{tmp}/run", "--max-steps", "-1"], ["max_steps"]),
    (["train"], ["Missing option", "--out"]),
    # fit-head
    (["fit-head", "--checkpoint", "{tmp}"], ["{tmp}", "no best.pt"]),
    (["fit-head", "--checkpoint", str(CHECKPOINT.parent), "--data", MISSING], ["--data", MISSING]),
    (["fit-head"], ["Missing option", "--checkpoint"]),
    # benchmark
    (["benchmark", "--out", "{tmp}/b", "--data", MISSING], [MISSING, "not found"]),
    (["benchmark", "--out", "{tmp}/b", "--profile", "nope"], ["--profile", "unknown profile 'nope'"]),
    (["benchmark", "--out", "{tmp}/b", "--seeds", "0"], ["--seeds"]),
    (["benchmark", "--out", "{tmp}/b", "--train-task", "Knot_Tying"], ["--train-task and --test-task"]),
    # export
    *[(["export", "--checkpoint", path, "--out", "{tmp}/m.onnx"], [path, what])
      for path, what in (EMPTY_CK, RANDOM_CK, TRUNCATED_CK, EVIL_CK)],
    (["export", "--checkpoint", "{tmp}", "--out", "{tmp}/m.onnx"], ["{tmp}/best.pt", "no checkpoint"]),
    (["export", "--checkpoint", str(CHECKPOINT), "--format", "tflite"], ["--format", "unknown format"]),
    (["export", "--checkpoint", str(CHECKPOINT), "--tolerance", "-1"], ["--tolerance"]),
    # bench-latency
    (["bench-latency", "--data", MISSING], ["--data", MISSING]),
    (["bench-latency", "--checkpoint", "{tmp}/truncated.pt"], ["{tmp}/truncated.pt", "truncated or corrupt"]),
    (["bench-latency", "--ticks", "0"], ["--ticks"]),
    (["bench-latency", "--threads", "0"], ["--threads"]),
    (["bench-latency", "--estimators", "", "--backends", ""], ["nothing to time"]),
    (["bench-latency", "--backends", "eager,tflite"], ["--backends", "unknown backend 'tflite'"]),
    (["bench-latency", "--condition", "c99"], ["--condition", "c99"]),
    # tune
    (["tune", "--out", "{tmp}/t", "--data", MISSING], ["--data", MISSING]),
    (["tune", "--out", "{tmp}/t", "--config", "{tmp}/bad.toml"], ["{tmp}/bad.toml", "lr"]),
    (["tune", "--out", "{tmp}/t", "--model", "bert"], ["--model", "unknown model 'bert'"]),
    (["tune", "--out", "{tmp}/t", "--trials", "0"], ["--trials"]),
    (["tune", "--out", "{tmp}/t", "--timeout", "0"], ["--timeout"]),
    (["tune", "--out", "{tmp}/t", "--storage", "bogus://x"], ["--storage", "bogus"]),
    # the root
    (["nosuch"], ["No such command 'nosuch'"]),
    (["--bogus"], ["No such option", "--bogus"]),
]


def _run(args: list[str]):
    return CliRunner().invoke(app, args)


@pytest.mark.parametrize(("args", "words"), CASES, ids=[" ".join(a)[:70] for a, _ in CASES])
def test_a_bad_command_line_is_one_line_and_exit_2(files: Path, args: list[str], words: list[str]) -> None:
    args = [a.format(tmp=files) for a in args]
    r = _run(args)
    assert "Traceback" not in r.output, r.output
    assert r.exit_code == USAGE, (r.exit_code, r.output)
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    for w in words:
        assert w.format(tmp=files) in lines[0], (w, lines[0])
    assert r.stdout == ""  # nothing half-done was printed
    assert not (files / "run").exists() and not (files / "t").exists()  # failed before creating --out


def test_demo_unknown_trial_names_it() -> None:  # the one case that must load the (synthetic) data first
    r = _run(["demo", "--trial", "no_such_trial"])
    assert r.exit_code == USAGE and "Traceback" not in r.output
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and "unknown trial 'no_such_trial'" in lines[0], r.stderr


def test_a_run_that_cannot_go_on_is_one_line_and_exit_1() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        r = _run(["demo", "--port", str(busy.getsockname()[1]), "--seconds", "1"])
    assert r.exit_code == FAILURE and "Traceback" not in r.output, r.output
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "in use" in lines[0], r.stderr


@pytest.mark.parametrize(("exc", "code", "words"), [
    (CheckpointError("x.pt: empty file"), USAGE, "x.pt: empty file"),
    (FileNotFoundError("no checkpoint at x"), USAGE, "no checkpoint at x"),
    (ValueError("line one\nline two"), USAGE, "line one line two"),
    (LockHeldError("out is in use by pid 7"), FAILURE, "pid 7"),
    (OSError(28, "No space left on device"), FAILURE, "No space left"),
    (NotFittedError("call fit first"), FAILURE, "internal error (NotFittedError: call fit first)"),
    (KeyError("model_state"), FAILURE, "internal error (KeyError: 'model_state'); TIPCAST_DEBUG=1"),
])
def test_classify(exc: Exception, code: int, words: str) -> None:
    message, got = classify(exc)
    assert got == code and words in message and "\n" not in message


def test_tipcast_debug_lets_the_exception_through(files: Path, monkeypatch) -> None:
    monkeypatch.setenv("TIPCAST_DEBUG", "1")
    r = _run(["export", "--checkpoint", str(files / "random.pt")])
    assert isinstance(r.exception, CheckpointError), r.output


def _python_m(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=300, env=env,
                          cwd=REPO)


@pytest.mark.slow
def test_python_m_runs_the_commands_and_errors_are_one_line() -> None:
    # `python -m tipcast.cli.main simulate` used to say "No such command" (its commands went to a second copy)
    r = _python_m("-m", "tipcast.cli.main", "simulate", "--condition", "c1", "--steps", "50")
    assert r.returncode == 0 and "loss rate" in r.stdout, r.stderr
    r = _python_m("-m", "tipcast", "evaluate", "--traces", "0")
    assert r.returncode == USAGE and r.stdout == "", r
    assert r.stderr.splitlines() == ["error: Invalid value for '--traces': Input should be greater than or "
                                     "equal to 1 (see 'tipcast evaluate --help')"]
