"""The key acceptance check of the recordings issue: JIGSAWS Knot_Tying written out by an independent
writer (tests/data_writers/jigsaws_exports.py: CSV, Parquet in mm and ms, ROS 2 mcap bags with PoseStamped
and TwistStamped per PSM) -> ``tipcast import`` -> ``tipcast evaluate --data DIR`` gives the rows of the
native loader, to 1e-9 mm, for hold-last and damped velocity on c1, c3, b2.

The only difference allowed is one fitted parameter the metrics do not depend on: the bags carry no master
side, so the plausibility gate's speed limit of the two master arms is 0 there (their velocity is 0 too,
so no frame is refused; the rows prove it).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from tests.data_writers import jigsaws_exports
from typer.testing import CliRunner

from tipcast.cli.main import app

pytestmark = [pytest.mark.jigsaws, pytest.mark.slow]
EVALUATE = ["evaluate", "--task", "Knot_Tying", "--estimators", "hold-last,damped-velocity",
            "--conditions", "c1,c3,b2"]
IMPORTS = {
    "csv": [],
    "parquet": ["--time", "time_ms", "--time-unit", "ms", "--unit", "mm"],
    "mcap": [],
}


def _run(args: list[str]) -> None:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output


def _rows(path: Path) -> list[dict]:
    return json.loads(path.read_text())["results"]


def _max_diff(a, b, where: str = "") -> float:
    if isinstance(a, dict):
        assert set(a) == set(b), f"{where}: keys differ {set(a) ^ set(b)}"
        return max([_max_diff(a[k], b[k], f"{where}.{k}") for k in a], default=0.0)
    if isinstance(a, list):
        assert len(a) == len(b), f"{where}: lengths differ"
        return max([_max_diff(x, y, where) for x, y in zip(a, b, strict=True)], default=0.0)
    if isinstance(a, float) and isinstance(b, float):
        return 0.0 if a != a and b != b else abs(a - b)
    assert a == b, f"{where}: {a!r} != {b!r}"
    return 0.0


def test_jigsaws_through_csv_parquet_and_mcap_gives_the_native_rows(jigsaws_root: Path, tmp_path: Path
                                                                     ) -> None:
    jigsaws_exports.main([str(jigsaws_root), str(tmp_path / "exports")])
    _run([*EVALUATE, "--data", str(jigsaws_root), "--json", str(tmp_path / "native.json")])
    native = _rows(tmp_path / "native.json")
    assert len(native) == 6
    for fmt, flags in IMPORTS.items():
        out = tmp_path / f"ds_{fmt}"
        _run(["import", str(tmp_path / "exports" / fmt), "--task", "Knot_Tying", "--out", str(out), *flags])
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["rate_hz"] == 30.0 and len(manifest["trials"]) == 36 and not manifest["pauses"]
        _run([*EVALUATE, "--data", str(out), "--json", str(tmp_path / f"{fmt}.json")])
        rows = _rows(tmp_path / f"{fmt}.json")
        for a, b in zip(native, rows, strict=True):
            pa, pb = a.pop("params"), b.pop("params")
            if fmt == "mcap":  # no master side in the bags: their gate speed limit is 0 (see the docstring)
                pa["gate"]["speed_limit"], pb["gate"]["speed_limit"] = (pa["gate"]["speed_limit"][2:],
                                                                        pb["gate"]["speed_limit"][2:])
            assert _max_diff(pa, pb, "params") <= 1e-12
            assert _max_diff(a, b, f"{fmt} {a['estimator']} {a['condition']}") <= 1e-9  # mm, and every metric
            a["params"], b["params"] = pa, pb
