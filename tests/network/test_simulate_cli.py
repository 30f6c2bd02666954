"""`tipcast simulate`: statistics, JSON, trace file, study-matrix warning, plot, errors."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from tipcast.cli.main import app
from tipcast.network import resolve_condition, simulate_trace

runner = CliRunner()


def test_json_and_trace_out(tmp_path):
    out = tmp_path / "trace.txt"
    r = runner.invoke(app, ["simulate", "--condition", "c2", "--steps", "20000", "--seed", "3", "--json",
                            "--trace-out", str(out)])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["analytic"]["loss_rate"] == pytest.approx(0.225)
    assert doc["measured"]["loss_rate"] == pytest.approx(0.225, abs=0.02)
    text = out.read_text().strip()
    assert len(text) == 20000 and set(text) <= {"0", "1"}
    expected = simulate_trace("c2", 20000, 3).received
    assert np.array_equal(np.frombuffer(text.encode(), np.uint8) == ord("1"), expected)
    assert doc["measured"]["loss_rate"] == pytest.approx(1 - expected.mean())


def _number(text: str, label: str) -> float:
    """The first number after ``label`` at the start of a line of the printed statistics."""
    m = re.search(rf"^{re.escape(label)}\s+([\d.]+)", text, re.M)
    assert m, f"no {label!r} line in:\n{text}"
    return float(m[1])


def test_matrix_warns_about_50_percent():
    r = runner.invoke(app, ["simulate", "--matrix", "0.1", "0.3", "--steps", "5000"])
    assert r.exit_code == 0, r.output
    assert "exactly 50 %" in r.output
    assert _number(r.output, "loss rate") == pytest.approx(50.0, abs=3.0)  # what the warning says


def test_netem_with_delay_prints_jitter():
    r = runner.invoke(app, ["simulate", "--netem", "loss random 5% delay 50ms 10ms deadline 55ms",
                            "--steps", "3000"])
    assert r.exit_code == 0, r.output
    # delay 50 ms +- 10 ms uniform: std 10/sqrt(3) ms; RFC 3550 jitter estimates E|D_i - D_i-1| = 20/3 ms;
    # P(delay > 55 ms) = 1/4 of the received packets arrive after the deadline
    assert _number(r.output, "delay mean") == pytest.approx(50.0, abs=1.0)
    assert _number(r.output, "delay std") == pytest.approx(10 / 3**0.5, abs=0.6)
    assert _number(r.output, "RFC 3550 jitter") == pytest.approx(20 / 3, abs=2.0)
    received = 3000 * (1 - _number(r.output, "loss rate") / 100)
    assert _number(r.output, "late (> 55 ms)") / received == pytest.approx(0.25, abs=0.04)


@pytest.mark.parametrize(("args", "message"), [
    (["--steps", "10"], "give exactly one of --condition, --netem, --matrix"),
    (["--condition", "c1", "--netem", "loss 5%"], "give exactly one of"),
    (["--condition", "c9"], "--condition: unknown condition 'c9'"),
    (["--condition", ""], "--condition: unknown condition ''"),
    (["--matrix", "0", "0.3"], "--matrix: P_B must be in (0, 1]"),
    (["--condition", "c1", "--steps", "0"], "'--steps': Input should be greater than or equal to 1"),
    (["--netem", ""], "--netem: netem string '' is empty"),  # was a TypeError
    (["--netem", "   "], "--netem: netem string '   ' is empty"),
    (["--netem", "c1"], "--netem: netem string 'c1': unknown keyword 'c1'"),  # a preset is not a netem string
    (["--netem", "loss state 0.05 bogus"], "unknown keyword 'bogus'"),
    (["--netem", "loss gemodel"], "expected p (at end of string)"),
    (["--netem", "loss state 5% 30% 10% 20% 96%"], "p13 + p14 = 101 % > 100 %"),
    (["--netem", "delay 1e999s"], "delay must be a finite time >= 0"),
    (["--netem", "loss \u0661\u0660%"], "expected 'random P'"),
    (["--netem", "loss 5% delay 5ms delay 6ms"], "delay given twice (first at token 3)"),
    (["--condition", "c1", "--plot", "x.png", "--data", "/nonexistent"], "--data: /nonexistent: dataset"),
])
def test_bad_arguments_fail_in_one_line(args, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["simulate", *args])
    assert r.exit_code == 2, r.output
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], r.stderr
    assert "Traceback" not in r.output


def test_netem_string_reads_as_resolve_condition_does():
    """The CLI parses --netem itself; the channel (and so the trace seed) must be the same as before."""
    netem = " loss state 5% 30% 10% 20% 1% "
    r = runner.invoke(app, ["simulate", "--netem", netem, "--steps", "4000", "--json"])
    assert r.exit_code == 0, r.output
    expected = simulate_trace(resolve_condition("loss state 5% 30% 10% 20% 1%"), 4000, 0).received
    assert json.loads(r.stdout)["measured"]["loss_rate"] == pytest.approx(1 - expected.mean(), abs=0)


def test_plot(tmp_path):
    png = tmp_path / "fig2.png"
    r = runner.invoke(app, ["simulate", "--condition", "b1", "--steps", "100", "--plot", str(png)])
    assert r.exit_code == 0, r.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
