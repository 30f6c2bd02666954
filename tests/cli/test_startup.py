"""Start-up of the CLI (issue 30, item 4): ``tipcast --help`` and a bad flag or key of the robot commands
answer without importing the heavy modules (torch, pandas, matplotlib, scipy, cyclonedds, the estimators).

Checked on ``sys.modules`` in a fresh interpreter (robust on a busy machine, where a wall time is not);
the time itself is measured once and only bounded loosely.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

SRC = str(Path(__file__).resolve().parents[2] / "src")
HEAVY = ("torch", "pandas", "matplotlib", "scipy", "sklearn", "cyclonedds", "rosbags", "onnxruntime",
         "numpy", "tipcast.estimators", "tipcast.kinematics", "tipcast.bridge")

PROBE = """
import json, sys
heavy = json.loads(sys.argv[2])
sys.argv = ["tipcast", *json.loads(sys.argv[1])]
from tipcast.cli.main import main
try:
    main()
except SystemExit as exc:
    code = exc.code
print(json.dumps({"code": code, "heavy": [m for m in heavy if m in sys.modules]}),
      file=sys.stderr)
"""


def _probe(args: list[str]) -> tuple[dict, str, float]:
    env = {**os.environ, "PYTHONPATH": SRC}
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", PROBE, json.dumps(args), json.dumps(HEAVY)],
                         capture_output=True, text=True, env=env, timeout=120)
    wall = time.perf_counter() - t0
    last = res.stderr.strip().splitlines()[-1]
    return json.loads(last), res.stderr + res.stdout, wall


def test_importing_the_cli_loads_nothing_heavy() -> None:
    code = f"import sys, tipcast.cli.main; print([m for m in {HEAVY!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": SRC}).stdout.strip()
    assert out == "[]", out


@pytest.mark.parametrize("args, code", [
    (["--help"], 0),
    (["patient", "--listen", "127.0.0.1:0", "--key", "/nonexistent"], 2),
    (["patient", "--listen", "nowhere", "--key", "/nonexistent"], 2),
    (["patient", "--listen", "127.0.0.1:0", "--key", "/nonexistent", "--rate", "0"], 2),
    (["surgeon", "--to", "127.0.0.1:9", "--key", "/nonexistent"], 2),
    (["surgeon", "--to", "127.0.0.1:9", "--key", "/nonexistent", "--ros-input", "x", "--data", "y"], 2),
])
def test_help_and_a_bad_flag_or_key_answer_without_heavy_imports(args: list[str], code: int) -> None:
    result, output, wall = _probe(args)
    assert result["code"] == code, output
    assert result["heavy"] == [], output
    if code == 2:
        assert "error: " in output and "Traceback" not in output, output
    # measured on the shared 2-core machine: 0.2-0.4 s (was ~7 s); loose here, as the machine may be busy
    assert wall < 10, wall
