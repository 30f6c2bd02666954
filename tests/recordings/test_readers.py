"""The readers: delimited text (header or not, by name or index, units), TOML mappings, Parquet, per-arm
files on their own clocks, ROS 2 (mcap, sqlite3) and ROS 1 bags, names from paths, and the dataset that
``--data`` reads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from tests.recordings.helpers import path_at, write_bag, write_csv
from typer.testing import CliRunner

from tipcast.cli.main import app
from tipcast.kinematics import SCHEMA, load_or_synthesize
from tipcast.kinematics.recordings import ImportOptions, Mapping, import_dataset, load_mapping, read_dataset
from tipcast.kinematics.recordings.mapping import ArmColumns
from tipcast.kinematics.recordings.names import names_from_path

T = np.arange(200) / 100.0  # 2 s at 100 Hz
ARMS = {"PSM2": path_at(T, 0), "PSM1": path_at(T, 1)}  # dVRK: PSM2 is the left arm


def _import(src: Path, out: Path, **kw) -> tuple[list, dict]:
    manifest = import_dataset(src, out, ImportOptions(**kw))
    return read_dataset(out), manifest


def _positions(trials: list) -> np.ndarray:
    return np.concatenate([t.psm_position for t in trials])


def test_csv_with_header_by_names(tmp_path: Path) -> None:
    (tmp_path / "src").mkdir()
    write_csv(tmp_path / "src" / "Suturing_C002.csv", T, ARMS)
    trials, m = _import(tmp_path / "src", tmp_path / "out")
    assert m["rate_hz"] == 100.0 and m["arms"] == {"PSM1": "psm_right", "PSM2": "psm_left"}
    (trial,) = trials
    assert (trial.name, trial.user, trial.task, trial.rate_hz) == ("Suturing_C002", "C", "Suturing", 100.0)
    np.testing.assert_array_equal(trial.psm_position, np.hstack([ARMS["PSM2"], ARMS["PSM1"]]))
    assert m["derived"] == ["psm_left.linear_velocity", "psm_right.linear_velocity"]
    v = trial.frames[:, SCHEMA.psm_velocity]  # causal: backward difference, 0 at tick 0
    np.testing.assert_allclose(v[1:], np.diff(trial.psm_position, axis=0) * 100.0)
    assert (v[0] == 0).all()


@pytest.mark.parametrize("sep", [" ", "\t", ";"])
def test_headerless_by_index_in_um_and_ms(tmp_path: Path, sep: str) -> None:
    data = np.column_stack([T * 1e3, ARMS["PSM1"] * 1e6])
    lines = ["   " + sep.join(f"{v:.6f}" for v in row) + "  " for row in data] if sep == " " else \
        [sep.join(f"{v:.6f}" for v in row) for row in data]
    (tmp_path / "a.txt").write_text("\n".join(lines) + "\n")
    mapping = Mapping(time=1, time_unit="ms", position_unit="um",
                      arms={"PSM1": ArmColumns(position=[2, 3, 4])})
    (trial,), m = _import(tmp_path / "a.txt", tmp_path / "out", mapping=mapping)
    np.testing.assert_allclose(trial.psm_position[:, :3], ARMS["PSM1"], atol=1e-12)
    # one arm: the second PSM block is a copy (pooled metrics are then the one arm's)
    np.testing.assert_array_equal(trial.psm_position[:, 3:], trial.psm_position[:, :3])
    assert m["rate_hz"] == 100.0


def test_toml_mapping_and_parquet(tmp_path: Path) -> None:
    cols = {"stamp_ns": (T * 1e9).astype(np.int64), "ax": ARMS["PSM1"][:, 0] * 1e3,
            "ay": ARMS["PSM1"][:, 1] * 1e3, "az": ARMS["PSM1"][:, 2] * 1e3}
    pq.write_table(pa.table(cols), tmp_path / "run7.parquet")
    (tmp_path / "m.toml").write_text('time = "stamp_ns"\ntime_unit = "ns"\nposition_unit = "mm"\n'
                                     '[arms.left]\nposition = ["ax", "ay", "az"]\n')
    mapping = load_mapping(tmp_path / "m.toml")
    (trial,), m = _import(tmp_path / "run7.parquet", tmp_path / "out", mapping=mapping, user="u1",
                          task="Suturing")
    assert (trial.name, trial.user, trial.task) == ("run7", "u1", "Suturing")
    np.testing.assert_allclose(trial.psm_position[:, :3], ARMS["PSM1"], atol=1e-15)
    assert m["mapping"]["time"] == "stamp_ns" and m["arms"] == {"left": "psm_left"}


def test_per_arm_files_on_their_own_clocks(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    for arm, offset in (("PSM1", 0.0), ("PSM2", 0.0037)):
        t = np.sort(offset + np.arange(400) / 200.0 + rng.uniform(-5e-4, 5e-4, 400))  # ~200 Hz, jitter
        (tmp_path / f"k3_{arm}.csv").write_text("time,x,y,z\n" + "\n".join(
            ",".join(repr(float(v)) for v in row) for row in np.column_stack([t, path_at(t, int(arm[-1]))])))
    (trial,), m = _import(tmp_path, tmp_path / "out", mapping=Mapping(files="{trial}_{arm}"), rate_hz=200.0)
    assert trial.name == "k3" and m["rate_hz"] == 200.0
    t = m["trials"][0]["t0_s"] + np.arange(len(trial)) / 200.0
    assert t[0] >= 0.0037 - 5e-4  # the grid starts where both arms have data
    truth = np.hstack([path_at(t, 2), path_at(t, 1)])  # PSM2 is the left arm (dVRK)
    assert np.abs(trial.psm_position - truth).max() < 2e-6  # linear interpolation of a smooth 2 cm path


@pytest.mark.parametrize("kind", ["mcap", "sqlite3", "ros1"])
def test_bags(tmp_path: Path, kind: str) -> None:
    src = tmp_path / ("Knot_Tying_D004.bag" if kind == "ros1" else "Knot_Tying_D004")
    write_bag(src, T, ARMS, storage=kind)
    (trial,), m = _import(src, tmp_path / "out")
    assert (trial.name, trial.user, trial.task, m["rate_hz"]) == ("Knot_Tying_D004", "D", "Knot_Tying", 100.0)
    np.testing.assert_array_equal(trial.psm_position, np.hstack([ARMS["PSM2"], ARMS["PSM1"]]))


def test_out_of_order_and_duplicate_samples_are_counted(tmp_path: Path) -> None:
    t, pos = T.copy(), ARMS["PSM1"].copy()
    t[[10, 11]], pos[[10, 11]] = t[[11, 10]], pos[[11, 10]]  # one swapped pair
    t, pos = np.insert(t, 51, t[50]), np.insert(pos, 51, pos[50] + 1e-3, axis=0)  # a repeated stamp
    write_csv(tmp_path / "a.csv", t, {"PSM1": pos})
    (trial,), m = _import(tmp_path / "a.csv", tmp_path / "out")
    assert m["problems"]["reordered"] == 1 and m["problems"]["duplicates"] == 1
    np.testing.assert_array_equal(trial.psm_position[:, :3], ARMS["PSM1"])  # the first of a pair is kept


def test_names_from_paths() -> None:
    root = Path("/r")
    assert names_from_path(Path("/r/Knot_Tying_B001.csv"), root, None, None, None).user == "B"
    n = names_from_path(Path("/r/s07/suture_3.txt"), root, "s{user}/{task}_{rep}", None, None)
    assert (n.user, n.task, n.trial) == ("07", "suture", "s07/suture_3")
    n = names_from_path(Path("/r/Needle_Passing_C003_PSM2.csv"), root, "{trial}_{arm}", None, None)
    assert (n.trial, n.arm, n.user, n.task) == ("Needle_Passing_C003", "PSM2", "C", "Needle_Passing")


def test_dataset_is_what_data_reads_and_inspect_summarises_it(tmp_path: Path) -> None:
    (tmp_path / "src").mkdir()
    for user in "BCDE":
        write_csv(tmp_path / "src" / f"Lab_Task_{user}001.csv", T, ARMS)
    r = CliRunner().invoke(app, ["import", str(tmp_path / "src"), "--out", str(tmp_path / "ds")])
    assert r.exit_code == 0, r.output
    trials = load_or_synthesize(tmp_path / "ds", "Knot_Tying")  # one task: any --task serves it
    assert [t.user for t in trials] == list("BCDE") and {t.rate_hz for t in trials} == {100.0}
    r = CliRunner().invoke(app, ["inspect", str(tmp_path / "ds"), "--plot", str(tmp_path / "f.png")])
    assert r.exit_code == 0, r.output
    assert "rate: 100 Hz" in r.output and "users: B, C, D, E" in r.output and "problems: none" in r.output
    assert (tmp_path / "f.png").stat().st_size > 1000
    r = CliRunner().invoke(app, ["inspect", str(tmp_path / "src")])  # a source, without importing
    assert r.exit_code == 0 and "trials: 4" in r.output, r.output
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert manifest["format"] == "tipcast-dataset" and len(manifest["source"]["sha256"]) == 64
