"""Each kind of bad recording: ``tipcast import`` exits 2 with one ``error:`` line naming the file (and the
row, column or topic) and what is wrong, no traceback."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tests.recordings.helpers import path_at, write_bag, write_csv
from typer.testing import CliRunner

from tipcast.cli.main import app

T = np.arange(50) / 100.0


def _fail(args: list[str], *words: str) -> str:
    r = CliRunner().invoke(app, args)
    lines = r.stderr.splitlines()
    assert r.exit_code == 2, (r.exit_code, r.output)
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def _import(src: Path, tmp: Path, *flags: str) -> list[str]:
    return ["import", str(src), "--out", str(tmp / "out"), *flags]


def test_empty_file(tmp_path: Path) -> None:
    (tmp_path / "a.csv").write_text("")
    _fail(_import(tmp_path / "a.csv", tmp_path), "a.csv", "empty")


def test_header_without_rows(tmp_path: Path) -> None:
    (tmp_path / "a.csv").write_text("t,PSM1_x,PSM1_y,PSM1_z\n")
    _fail(_import(tmp_path / "a.csv", tmp_path), "a.csv", "empty")


def test_one_sample(tmp_path: Path) -> None:
    write_csv(tmp_path / "a.csv", T[:1], {"PSM1": path_at(T[:1])})
    _fail(_import(tmp_path / "a.csv", tmp_path), "a.csv", "line 2", "only one sample")


def test_time_going_backwards_beyond_reordering(tmp_path: Path) -> None:
    t = np.concatenate([np.arange(100) / 100.0, np.arange(100) / 100.0])  # two files glued: clock restarts
    write_csv(tmp_path / "a.csv", t, {"PSM1": path_at(t)})
    _fail(_import(tmp_path / "a.csv", tmp_path), "a.csv", "line 102", "time goes backwards")


def test_nan(tmp_path: Path) -> None:
    pos = path_at(T)
    pos[7, 1] = np.nan
    write_csv(tmp_path / "a.csv", T, {"PSM1": pos})
    _fail(_import(tmp_path / "a.csv", tmp_path), "a.csv", "line 9", "not a number")


def test_not_a_number_token(tmp_path: Path) -> None:
    path = write_csv(tmp_path / "a.csv", T, {"PSM1": path_at(T)})
    lines = path.read_text().splitlines()
    lines[4] = lines[4].replace(",", ",abc,", 1).replace(",abc,", ",", 1).rsplit(",", 1)[0] + ",abc"
    path.write_text("\n".join(lines) + "\n")
    _fail(_import(path, tmp_path), "a.csv", "line 5", "'abc' is not a number")


def test_positions_beyond_10_m_after_the_unit(tmp_path: Path) -> None:
    write_csv(tmp_path / "a.csv", T, {"PSM1": path_at(T) * 1e3})  # millimetres, declared as metres
    _fail(_import(tmp_path / "a.csv", tmp_path), "a.csv", "beyond the physical bound 10 m")
    write_csv(tmp_path / "b.csv", T, {"PSM1": path_at(T) * 1e6})  # micrometres, declared as mm
    _fail(_import(tmp_path / "b.csv", tmp_path, "--unit", "mm"), "b.csv", "line 2", "wrong unit?")


def test_missing_columns(tmp_path: Path) -> None:
    write_csv(tmp_path / "a.csv", T, {"PSM1": path_at(T)})
    _fail(_import(tmp_path / "a.csv", tmp_path, "--arm", "PSM1=PSM1_x,PSM1_y,PSM1_w"), "a.csv",
          "missing column 'PSM1_w'")
    _fail(_import(tmp_path / "a.csv", tmp_path, "--time", "7"), "a.csv", "column 7", "has 4 columns")
    write_csv(tmp_path / "b.csv", T, {"PSM1": path_at(T)}, time_name="clock")
    _fail(_import(tmp_path / "b.csv", tmp_path), "b.csv", "no time column")
    write_csv(tmp_path / "c.csv", T, {"PSM1": path_at(T)}, header=False)
    _fail(_import(tmp_path / "c.csv", tmp_path), "c.csv", "no header line")


def test_corrupt_bag(tmp_path: Path) -> None:
    (tmp_path / "broken.bag").write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    _fail(_import(tmp_path / "broken.bag", tmp_path), "broken.bag", "not a readable ROS bag")
    bag = write_bag(tmp_path / "trial", T, {"PSM1": path_at(T)})
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: len(mcap.read_bytes()) // 2])  # truncated
    _fail(_import(bag, tmp_path), "trial", "not a readable ROS bag")


def test_bag_without_pose_topics(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "trial", T, {}, extra_string_topic=True)
    _fail(_import(bag, tmp_path), "trial", "no PoseStamped or TransformStamped topic", "/chatter")


def test_arms_without_overlapping_time(tmp_path: Path) -> None:
    write_csv(tmp_path / "t1_PSM1.csv", T, {"": path_at(T)})
    write_csv(tmp_path / "t1_PSM2.csv", T + 10.0, {"": path_at(T)})
    for p in tmp_path.glob("*.csv"):  # one-arm files: bare x, y, z
        p.write_text(p.read_text().replace("_x", "x").replace("_y", "y").replace("_z", "z"))
    _fail(_import(tmp_path, tmp_path, "--files", "{trial}_{arm}"), "arms without overlapping time",
          "PSM1 0..0.49 s", "PSM2 10..10.49 s")


@pytest.mark.parametrize(("flag", "unit", "kind"), [("--unit", "furlong", "position"),
                                                   ("--time-unit", "h", "time")])
def test_unknown_unit(tmp_path: Path, flag: str, unit: str, kind: str) -> None:
    write_csv(tmp_path / "a.csv", T, {"PSM1": path_at(T)})
    _fail(_import(tmp_path / "a.csv", tmp_path, flag, unit), f"unknown {kind} unit '{unit}'")


def test_bad_mapping_file(tmp_path: Path) -> None:
    (tmp_path / "m.toml").write_text('time = "t"\n[arms.PSM1]\nposition = ["x", "y"]\n')
    write_csv(tmp_path / "a.csv", T, {"PSM1": path_at(T)})
    _fail(_import(tmp_path / "a.csv", tmp_path, "--mapping", str(tmp_path / "m.toml")), "m.toml",
          "position needs 3 columns")
