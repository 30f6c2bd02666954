"""``tipcast patient`` / ``tipcast surgeon``: a bad option, address or key file is one ``error:`` line and
exit status 2, before anything is fitted or sent."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from tipcast.cli.main import app


@pytest.fixture
def key(tmp_path: Path) -> Path:
    path = tmp_path / "k"
    path.write_bytes(b"x" * 32)
    path.chmod(0o600)
    return path


@pytest.mark.parametrize("args, words", [
    (["patient", "--listen", "nowhere", "--key", "{key}"], "HOST:PORT"),
    (["patient", "--listen", "127.0.0.1:70000", "--key", "{key}"], "HOST:PORT"),
    (["patient", "--listen", "127.0.0.1:0", "--key", "{short}"], "at least 16"),
    (["patient", "--listen", "127.0.0.1:0", "--key", "{missing}"], "cannot read key file"),
    (["patient", "--listen", "127.0.0.1:0", "--key", "{key}", "--rate", "0"], "--rate"),
    (["patient", "--listen", "127.0.0.1:0", "--key", "{key}", "--jsonl", "a", "--csv", "b"], "not both"),
    (["patient", "--listen", "127.0.0.1:0", "--key", "{key}", "--estimator", "nope"], "nope"),
    (["patient", "--listen", "127.0.0.1:0", "--key", "{key}", "--operator-topic", "x"], "--ros"),
    (["patient", "--listen", "127.0.0.1:0", "--key", "{key}", "--measured"], "--ros"),
    (["patient", "--listen", "127.0.0.1:0", "--key", "{key}", "--frame-rate", "0"], "--frame-rate"),
    (["patient", "--listen", "127.0.0.1:0", "--key", "{key}", "--cpu", "4096"], "CPU 4096"),
    (["surgeon", "--to", "127.0.0.1", "--key", "{key}"], "HOST:PORT"),
    (["surgeon", "--to", "127.0.0.1:9", "--key", "{key}", "--ros-input", "a/b", "--data", "x"], "not both"),
    (["surgeon", "--to", "127.0.0.1:9", "--key", "{key}", "--ros-input", "a/b", "--condition", "c3"], "none"),
    (["surgeon", "--to", "127.0.0.1:9", "--key", "{key}", "--rate", "100"], "--ros-input"),
    (["surgeon", "--to", "127.0.0.1:9", "--key", "{key}", "--ros-input", "nowhere/x"], "left="),
    (["surgeon", "--to", "127.0.0.1:9", "--key", "{key}", "--data", "{missing}"], "--data"),
    (["surgeon", "--to", "127.0.0.1:9", "--key", "{key}", "--condition", "c9"], "c9"),
])
def test_bad_input_is_one_line_exit_2(args: list[str], words: str, key: Path, tmp_path: Path) -> None:
    short = tmp_path / "short"
    short.write_bytes(b"abc")
    names = {"key": str(key), "short": str(short), "missing": str(tmp_path / "missing")}
    result = CliRunner().invoke(app, [a.format(**names) for a in args])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert lines[-1].startswith("error: ") and words in lines[-1], result.output
    assert "Traceback" not in result.output
