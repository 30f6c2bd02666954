"""Fuzz the readers of what `tipcast import` and a lab write by hand (hypothesis), as
tests/test_readers_fuzz.py does for calibration, checkpoint and key files: a dataset's ``manifest.json``
(its trials, rate and optional ``split``) and a ``--mapping`` TOML file. Whatever the content, the reader
returns something usable or raises one ``KinematicsError`` line (the CLI's exit code 2): no other
exception (a traceback), no hang (each example has a deadline). YAML mappings are not read: a YAML file is
"not a valid TOML mapping", one line too."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tests.recordings.datasets import make_dataset
from tests.test_readers_fuzz import mutated_doc, values
from typer.testing import CliRunner

from tipcast.cli.main import app
from tipcast.kinematics import KinematicsError
from tipcast.kinematics.recordings.mapping import load_mapping
from tipcast.kinematics.sources import load_sources, split_sources

FAST = settings(max_examples=60, deadline=5000, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
_BUILT: dict[str, Path] = {}


def _dataset(tmp_path_factory) -> Path:
    if "ds" not in _BUILT:
        _BUILT["ds"] = make_dataset(tmp_path_factory.mktemp("fuzz"), users="BCDEF", seconds=2.0,
                                    split={"test": ["E"], "val": ["C"]})
    return _BUILT["ds"]


@pytest.fixture
def dataset(tmp_path_factory) -> Path:
    return _dataset(tmp_path_factory)


def _one_line(exc: BaseException) -> None:
    assert isinstance(exc, KinematicsError), f"{type(exc).__name__}: {exc}"
    assert "\n" not in str(exc) and len(str(exc)) < 1500, str(exc)


def _read(root: Path) -> None:
    """What every --data does with a dataset: read it and split it."""
    split = split_sources(load_sources([root]))
    assert split.train and split.val and split.test
    assert all(math.isfinite(t.rate_hz) and t.rate_hz > 0 for t in split.train)


def _manifest_doc(dataset: Path) -> dict:
    return json.loads((dataset / "manifest.json").read_text())


def _copy(dataset: Path, tmp_path: Path, text: str | bytes) -> Path:
    root = tmp_path / "copy"
    root.mkdir(exist_ok=True)
    if not (root / "trials").exists():
        (root / "trials").symlink_to(dataset / "trials")
    (root / "manifest.json").write_bytes(text if isinstance(text, bytes) else text.encode())
    return root


@FAST
@given(data=st.data())
def test_manifest_fuzz(dataset: Path, tmp_path: Path, data) -> None:
    doc = data.draw(mutated_doc(_manifest_doc(dataset)))
    root = _copy(dataset, tmp_path, json.dumps(doc, allow_nan=True))
    try:
        _read(root)
    except Exception as exc:  # noqa: BLE001 - the property: only a one-line KinematicsError
        _one_line(exc)


@FAST
@given(raw=st.binary(max_size=2000) | st.text(max_size=400).map(str.encode))
def test_manifest_fuzz_bytes(dataset: Path, tmp_path: Path, raw: bytes) -> None:
    root = _copy(dataset, tmp_path, raw)
    with pytest.raises(KinematicsError) as info:
        _read(root)
    _one_line(info.value)


@pytest.mark.parametrize("change,words", [
    ({"rate_hz": "30"}, "rate_hz: Input should be a valid number"),
    ({"split": {"test": ["E"]}}, "split.val: Field required"),
    ({"split": {"test": ["Q"], "val": ["C"]}}, "unknown user 'Q'; users present: B, C, D, E, F"),
    ({"trials": [{"name": "x", "user": "B", "task": "T", "ticks": 3, "file": "../../etc/passwd"}]},
     "outside the dataset folder"),
])
def test_bad_manifest_one_line_in_the_cli(dataset: Path, tmp_path: Path, change: dict, words: str) -> None:
    root = _copy(dataset, tmp_path, json.dumps({**_manifest_doc(dataset), **change}))
    res = CliRunner().invoke(app, ["evaluate", "--data", str(root)])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and words in lines[0], res.output


def _toml(v) -> str:
    """A TOML literal of a generated value (None, which TOML lacks, as a string)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(max(min(v, 2**63 - 1), -(2**63)))
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml(x)}" for k, x in v.items()) + "}"
    return json.dumps("" if v is None else str(v))


KEYS = ["time", "time_unit", "position_unit", "delimiter", "header", "files", "names", "arms", "position",
        "linear_velocity", "orientation", "gripper", "rotation", "angular_velocity"]
GOOD = {"time": "t", "time_unit": "ms", "position_unit": "mm", "delimiter": ",", "header": True,
        "names": "{user}_{rep}", "arms": {"PSM1": {"position": ["x1", "y1", "z1"], "gripper": "jaw1"},
                                          "PSM2": {"position": [2, 3, 4]}}}


@st.composite
def mapping_doc(draw) -> dict:
    if draw(st.booleans()):
        return draw(mutated_doc(GOOD))
    keys = draw(st.lists(st.sampled_from(KEYS) | st.text(max_size=5), max_size=5, unique=True))
    return {k: draw(values) for k in keys}


@FAST
@given(doc=mapping_doc())
def test_mapping_fuzz(tmp_path: Path, doc: dict) -> None:
    path = tmp_path / "mapping.toml"
    path.write_text("\n".join(f"{json.dumps(k)} = {_toml(v)}" for k, v in doc.items()) + "\n")
    try:
        m = load_mapping(path)
    except Exception as exc:  # noqa: BLE001 - the property: only a one-line KinematicsError
        _one_line(exc)
        return
    assert m.time_unit in ("s", "ms", "us", "µs", "ns")


@FAST
@given(raw=st.binary(max_size=1000) | st.text(max_size=300).map(str.encode))
def test_mapping_fuzz_bytes(tmp_path: Path, raw: bytes) -> None:
    path = tmp_path / "mapping.yaml"
    path.write_bytes(raw)
    try:
        load_mapping(path)
    except Exception as exc:  # noqa: BLE001
        _one_line(exc)


@pytest.mark.parametrize("column", ["strings", "nan"])
def test_bad_trial_file_is_one_line(dataset: Path, tmp_path: Path, column: str) -> None:
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = tmp_path / "edited"
    (root / "trials").mkdir(parents=True)
    (root / "manifest.json").write_text((dataset / "manifest.json").read_text())
    for f in (dataset / "trials").iterdir():
        table = pq.read_table(f)
        name = "psm_left.position.x"
        values = (pa.array(["x"] * table.num_rows) if column == "strings"
                  else pa.array(np.full(table.num_rows, np.nan)))
        table = table.set_column(table.column_names.index(name), name, values)
        pq.write_table(table, root / "trials" / f.name)
    with pytest.raises(KinematicsError, match="psm_left.position.x") as info:
        _read(root)
    _one_line(info.value)


def test_a_name_with_a_line_break_stays_on_one_line(dataset: Path, tmp_path: Path) -> None:
    doc = _manifest_doc(dataset)
    doc["trials"][0]["task"] = "Knot\nTying"  # two tasks now, neither the one asked for
    root = _copy(dataset, tmp_path, json.dumps(doc))
    with pytest.raises(KinematicsError, match=r"'Knot\\nTying'") as info:
        _read(root)
    _one_line(info.value)
