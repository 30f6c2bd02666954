"""Loader: real data, another task folder, and every bad-input case naming file and line."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pytest

from tipcast.kinematics import N_COLUMNS, KinematicsError, load_or_synthesize, load_task

META_ROW = "{name}\t{skill}\t{grs}\t2\t2\t2\t2\t2\t3\n"


def _frames(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.1, 0.1, (n, N_COLUMNS))


def make_task(root: Path, task: str = "Suturing", trials: dict[str, int] | None = None,
              meta: list[tuple[str, str, int]] | None = None) -> Path:
    """A tiny JIGSAWS-layout task folder: trial name -> frame count, meta rows (name, skill, grs)."""
    trials = trials if trials is not None else {f"{task}_B001": 12, f"{task}_C002": 15, f"{task}_E001": 10}
    if meta is None:
        meta = [(name, "NIE"[i % 3], 10 + i) for i, name in enumerate(trials)]
    kin = root / task / "kinematics" / "AllGestures"
    kin.mkdir(parents=True, exist_ok=True)
    for i, (name, n) in enumerate(trials.items()):
        np.savetxt(kin / f"{name}.txt", _frames(n, i), fmt="%14.6f")
    (root / task / f"meta_file_{task}.txt").write_text(
        "".join(META_ROW.format(name=n, skill=s, grs=g) for n, s, g in meta))
    return kin


def replace_line(path: Path, lineno: int, text: str) -> None:
    lines = path.read_text().splitlines(keepends=True)
    lines[lineno - 1] = text + "\n"
    path.write_text("".join(lines))


@pytest.mark.jigsaws
def test_real_knot_tying(jigsaws_root: Path) -> None:
    start = time.perf_counter()
    trials = load_task(jigsaws_root, "Knot_Tying")
    elapsed = time.perf_counter() - start
    assert len(trials) == 36
    assert [t.name for t in trials] == sorted(t.name for t in trials)
    assert {t.user for t in trials} == set("BCDEFGHI")
    assert all(t.name.startswith(f"Knot_Tying_{t.user}") and t.task == "Knot_Tying" for t in trials)
    assert {t.skill for t in trials} <= {"N", "I", "E"} and len({t.skill for t in trials}) == 3
    b001 = next(t for t in trials if t.name == "Knot_Tying_B001")
    assert (b001.skill, b001.grs, b001.grs_items) == ("N", 13.0, (2.0, 2.0, 2.0, 2.0, 2.0, 3.0))
    assert sum(len(t) for t in trials) == 62084
    for t in trials:
        assert t.frames.shape[1] == N_COLUMNS and np.isfinite(t.frames).all()
        assert np.abs(t.psm_position).max() < 1.0  # metres, not millimetres
    assert elapsed < 10  # generous on a shared 2-core box; ~1 s unloaded


def test_other_task_folder(tmp_path: Path) -> None:
    make_task(tmp_path, "Suturing")
    trials = load_task(tmp_path, "Suturing")
    assert [t.name for t in trials] == ["Suturing_B001", "Suturing_C002", "Suturing_E001"]
    assert [t.user for t in trials] == ["B", "C", "E"]
    assert [t.skill for t in trials] == ["N", "I", "E"]
    assert [t.grs for t in trials] == [10.0, 11.0, 12.0]
    assert [len(t) for t in trials] == [12, 15, 10]
    np.testing.assert_allclose(trials[0].frames, np.round(_frames(12, 0), 6))
    assert load_or_synthesize(tmp_path, "Suturing")[1].name == "Suturing_C002"


def test_synthetic_when_no_root() -> None:
    trials = load_or_synthesize(None)
    assert trials and all(t.task == "Synthetic" for t in trials)


def test_missing_root_and_task(tmp_path: Path) -> None:
    with pytest.raises(KinematicsError, match="nowhere"):
        load_task(tmp_path / "nowhere")
    with pytest.raises(KinematicsError, match="Needle_Passing"):
        load_task(tmp_path, "Needle_Passing")


def test_missing_meta_file(tmp_path: Path) -> None:
    make_task(tmp_path)
    (tmp_path / "Suturing" / "meta_file_Suturing.txt").unlink()
    with pytest.raises(KinematicsError, match="meta_file_Suturing.txt"):
        load_task(tmp_path, "Suturing")


def test_no_trials(tmp_path: Path) -> None:
    make_task(tmp_path, trials={}, meta=[("Suturing_B001", "N", 10)])
    with pytest.raises(KinematicsError, match="AllGestures: no trials"):
        load_task(tmp_path, "Suturing")


def test_wrong_column_count(tmp_path: Path) -> None:
    kin = make_task(tmp_path)
    replace_line(kin / "Suturing_C002.txt", 7, " ".join(["0.1"] * 75))
    with pytest.raises(KinematicsError, match=r"Suturing_C002\.txt, line 7: expected 76 columns, got 75"):
        load_task(tmp_path, "Suturing")


def test_wrong_column_count_on_every_line(tmp_path: Path) -> None:
    kin = make_task(tmp_path)
    np.savetxt(kin / "Suturing_B001.txt", np.zeros((5, 77)))  # consistent but wrong width
    with pytest.raises(KinematicsError, match=r"Suturing_B001\.txt, line 1: expected 76 columns, got 77"):
        load_task(tmp_path, "Suturing")


def test_non_numeric_token(tmp_path: Path) -> None:
    kin = make_task(tmp_path)
    replace_line(kin / "Suturing_E001.txt", 4, " ".join(["0.1"] * 40 + ["abc"] + ["0.1"] * 35))
    with pytest.raises(KinematicsError, match=r"Suturing_E001\.txt, line 4, column 41: 'abc' is not a num"):
        load_task(tmp_path, "Suturing")


@pytest.mark.parametrize("token", ["nan", "inf", "-Infinity"])
def test_non_finite(tmp_path: Path, token: str) -> None:
    kin = make_task(tmp_path)
    replace_line(kin / "Suturing_B001.txt", 9, " ".join(["0.1"] * 2 + [token] + ["0.1"] * 73))
    expected = rf"Suturing_B001\.txt, line 9, column 3: non-finite value '{token}'"
    with pytest.raises(KinematicsError, match=expected):
        load_task(tmp_path, "Suturing")


def test_empty_trial(tmp_path: Path) -> None:
    kin = make_task(tmp_path)
    (kin / "Suturing_C002.txt").write_text("\n  \n")
    with pytest.raises(KinematicsError, match=r"Suturing_C002\.txt: empty trial"):
        load_task(tmp_path, "Suturing")


def test_listed_but_missing(tmp_path: Path) -> None:
    kin = make_task(tmp_path)
    (kin / "Suturing_C002.txt").unlink()
    with pytest.raises(KinematicsError, match=r"meta_file_Suturing\.txt, line 2: trial Suturing_C002 is"):
        load_task(tmp_path, "Suturing")


def test_unlisted_file_loads_with_warning(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    make_task(tmp_path, trials={"Suturing_B001": 5, "Suturing_D003": 6}, meta=[("Suturing_B001", "E", 20)])
    with caplog.at_level(logging.WARNING):
        trials = load_task(tmp_path, "Suturing")
    extra = trials[1]
    assert (extra.name, extra.user, extra.skill, extra.grs) == ("Suturing_D003", "D", "", None)
    assert "Suturing_D003" in caplog.text and "not listed" in caplog.text


def test_too_short(tmp_path: Path) -> None:
    make_task(tmp_path)
    assert len(load_task(tmp_path, "Suturing", min_length=10)) == 3
    with pytest.raises(KinematicsError, match=r"Suturing_E001\.txt: trial has 10 frames .*minimum length 11"):
        load_task(tmp_path, "Suturing", min_length=11)


@pytest.mark.parametrize(("row", "message"), [
    ("Suturing_B001\tX\t10\t2\t2\t2\t2\t2\t3", r"line 1: skill 'X'"),
    ("Suturing_B001\tN\tten\t2\t2\t2\t2\t2\t3", r"line 1, column 3: GRS value 'ten'"),
    ("Suturing_B001\tN\t10", r"line 1: expected 9 fields"),
    ("Knot_Tying_B001\tN\t10\t2\t2\t2\t2\t2\t3", r"line 1: trial name 'Knot_Tying_B001'"),
])
def test_bad_meta_row(tmp_path: Path, row: str, message: str) -> None:
    make_task(tmp_path)
    replace_line(tmp_path / "Suturing" / "meta_file_Suturing.txt", 1, row)
    with pytest.raises(KinematicsError, match=r"meta_file_Suturing\.txt, " + message):
        load_task(tmp_path, "Suturing")


def test_bad_file_name(tmp_path: Path) -> None:
    kin = make_task(tmp_path)
    np.savetxt(kin / "Suturing_B1.txt", _frames(3))
    with pytest.raises(KinematicsError, match=r"Suturing_B1\.txt: file name does not match"):
        load_task(tmp_path, "Suturing")


def test_error_is_value_error() -> None:
    assert issubclass(KinematicsError, ValueError)
