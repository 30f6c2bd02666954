"""The report's import weight: rendering a report must not load torch (~3 s, and not needed to read cells)."""

from __future__ import annotations

import subprocess
import sys


def test_report_does_not_import_torch():
    code = "import sys, tipcast.benchmark.report; assert 'torch' not in sys.modules, 'torch was imported'"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
