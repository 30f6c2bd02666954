"""Every experiment under experiments/ that keeps code runs at its tiny size, so none rots.

Each ``experiments/NAME/run.py`` is run in this process with ``--tiny`` (built-in synthetic data, or the
committed results it summarises; seconds each) and must print its result table. The registry's own rules are
checked too: every experiment has a README with a question, a command, a result and a decision, and the
experiments import tipcast, never the other way round.
"""

from __future__ import annotations

import ast
import runpy
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
EXPERIMENTS = REPO / "experiments"

#: the experiments that keep code, and a line each one's tiny run must print (its result table's header or
#: its summary line): a run that silently prints nothing fails
TINY = {
    "attention_cost": "| B | L | u = U |",
    "data_facts": "implied white-noise sigma",
    "engine": "all workers:",
    "governor": "| cond | cmd/raw lost RMSE |",
    "linear_ceiling": "| k | inputs | val C ratio | test E,I ratio |",
    "other_robot": "combined/best",
    "long_bursts": "| stage_long | 128 | 128 |",
    "trace_noise": "| estimator | condition |",
    "training_data": "| NP combined, speed augment |",
    "train_threads": "| setting | rep | alone steps/s |",
    "tune": "importance (fANOVA):",
}

#: folders other engineers own; their run.py may follow other conventions, so only a ``--tiny`` they declare
#: is run here
OTHERS = ("rates", "bridge_1khz", "results_unchanged", "peers", "import_hour")


def _run(script: Path, capsys) -> str:
    argv, threads = sys.argv, torch.get_num_threads()
    sys.argv = [str(script), "--tiny"]
    try:
        runpy.run_path(str(script), run_name="__main__")
    finally:  # some experiments pin torch to one thread, as they measure on one
        sys.argv = argv
        torch.set_num_threads(threads)
    return capsys.readouterr().out


def _with_tiny() -> list[str]:
    """Other engineers' experiments that declare a --tiny option."""
    return [n for n in OTHERS if (EXPERIMENTS / n / "run.py").exists()
            and "--tiny" in (EXPERIMENTS / n / "run.py").read_text()]


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(TINY))
def test_tiny_run_prints_its_result(name: str, capsys) -> None:
    out = _run(EXPERIMENTS / name / "run.py", capsys)
    assert TINY[name] in out, f"experiments/{name}/run.py --tiny did not print {TINY[name]!r}:\n{out[-2000:]}"


@pytest.mark.slow
@pytest.mark.parametrize("name", _with_tiny())
def test_other_tiny_runs(name: str, capsys) -> None:
    assert _run(EXPERIMENTS / name / "run.py", capsys).strip()


@pytest.mark.slow
def test_other_robot_heldout_tiny(capsys) -> None:
    """experiments/other_robot/heldout.py, the variants of combined scored on a held-out training user."""
    out = _run(EXPERIMENTS / "other_robot" / "heldout.py", capsys)
    assert "| base |" in out and "| union |" in out, out[-2000:]


def test_every_folder_with_code_runs_tiny_here() -> None:
    """A new experiment with a run.py must be added to TINY (or belong to another engineer's folder)."""
    with_code = {p.parent.name for p in EXPERIMENTS.glob("*/run.py")} - set(OTHERS)
    assert with_code == set(TINY)


@pytest.mark.parametrize("readme", sorted(p.parent.name for p in EXPERIMENTS.glob("*/README.md")
                                          if p.parent.name not in OTHERS))
def test_readme_has_question_command_result_decision(readme: str) -> None:
    text = (EXPERIMENTS / readme / "README.md").read_text()
    assert text.startswith(f"# {readme}\n")
    for section in ("## Command", "## Result", "## Decision"):
        assert f"\n{section}" in text, f"experiments/{readme}/README.md has no {section!r} section"
    assert text.split("## Decision", 1)[1].strip(), f"experiments/{readme}/README.md: empty decision"


def test_experiments_import_tipcast_never_the_reverse() -> None:
    for path in (REPO / "src" / "tipcast").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(n == "experiments" or n.startswith("experiments.") for n in names), path


def test_runner_lists_and_refuses_unknown(capsys) -> None:
    sys.path.insert(0, str(REPO))
    try:
        from experiments.__main__ import main
    finally:
        sys.path.remove(str(REPO))
    assert main([]) == 0
    listing = capsys.readouterr().out
    assert "trace_noise" in listing and "bound_feedback" in listing and "[result only]" in listing
    assert main(["no_such_experiment"]) == 2
    assert "no experiment 'no_such_experiment'" in capsys.readouterr().err
    assert main(["bound_feedback"]) == 2  # result only: no code to run
