"""Loader: real data, another task folder, and every bad-input case naming file and line."""

from __future__ import annotations

import codecs
import logging
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

from tipcast.kinematics import (
    N_COLUMNS,
    KinematicsError,
    load_or_synthesize,
    load_task,
    loader,
    read_kinematics,
    read_meta,
)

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


# --------------------------------------------------------------------------------------------------
# Hardening (issue 10): every bad input is one KinematicsError naming the file, the line and the column
# --------------------------------------------------------------------------------------------------

def _row(**columns: str) -> str:
    """A 76-value line of '0.1' with some 1-based columns replaced."""
    tokens = ["0.1"] * N_COLUMNS
    for key, token in columns.items():
        tokens[int(key[1:]) - 1] = token
    return " ".join(tokens)


def _raises(tmp_path: Path, file_name: str, where: str) -> str:
    """load_task raises a KinematicsError whose message names ``file_name`` and then ``where``."""
    with pytest.raises(KinematicsError) as info:
        load_task(tmp_path, "Suturing")
    message = str(info.value)
    assert re.search(re.escape(file_name) + re.escape(where), message), message
    assert "\n" not in message
    return message


def test_utf8_bom_is_dropped(tmp_path: Path) -> None:
    kin = make_task(tmp_path)
    plain = load_task(tmp_path, "Suturing")
    for path in (kin / "Suturing_C002.txt", tmp_path / "Suturing" / "meta_file_Suturing.txt"):
        path.write_bytes(codecs.BOM_UTF8 + path.read_bytes())
    with_bom = load_task(tmp_path, "Suturing")
    assert [t.name for t in with_bom] == [t.name for t in plain]
    for a, b in zip(with_bom, plain, strict=True):
        assert np.array_equal(a.frames, b.frames) and (a.skill, a.grs) == (b.skill, b.grs)


def test_crlf_line_ends_load(tmp_path: Path) -> None:
    kin = make_task(tmp_path)
    path = kin / "Suturing_B001.txt"
    expected = load_task(tmp_path, "Suturing")[0].frames
    path.write_bytes(path.read_bytes().replace(b"\n", b"\r\n"))
    assert np.array_equal(load_task(tmp_path, "Suturing")[0].frames, expected)
    replace_line(path, 3, _row(c5="abc"))  # line numbers still count CRLF lines once
    _raises(tmp_path, "Suturing_B001.txt", ", line 3, column 5: 'abc' is not a number")


@pytest.mark.parametrize("meta", [False, True])
def test_latin1_byte(tmp_path: Path, meta: bool) -> None:
    kin = make_task(tmp_path)
    path = tmp_path / "Suturing" / "meta_file_Suturing.txt" if meta else kin / "Suturing_C002.txt"
    lines = path.read_bytes().splitlines(keepends=True)
    lines[1] = b"Suturing_C002\tN\t10\t2\t2\t2\t2\t2\t3 caf\xe9\n" if meta else b"0.1 caf\xe9 " + lines[1]
    path.write_bytes(b"".join(lines))
    message = _raises(tmp_path, path.name, ", line 2, column " + ("35" if meta else "8"))
    assert "byte 0xe9 is not UTF-8" in message


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-le"])
@pytest.mark.parametrize("meta", [False, True])
def test_utf16(tmp_path: Path, encoding: str, meta: bool) -> None:
    kin = make_task(tmp_path)
    path = tmp_path / "Suturing" / "meta_file_Suturing.txt" if meta else kin / "Suturing_E001.txt"
    path.write_bytes(path.read_text().encode(encoding))
    if encoding == "utf-16":  # with a byte-order mark
        message = _raises(tmp_path, path.name, ", line 1: UTF-16 text")
    else:
        message = _raises(tmp_path, path.name, ", line 1, column 2: NUL byte")
        assert "UTF-16 text without a byte-order mark" in message


def test_binary_file(tmp_path: Path) -> None:
    kin = make_task(tmp_path)
    path = kin / "Suturing_B001.txt"
    head = b"".join(path.read_bytes().splitlines(keepends=True)[:2])
    path.write_bytes(head + b"\x7fELF\x02\x01\x01\x00\x00\x00" + bytes(range(256)) * 4)
    message = _raises(tmp_path, "Suturing_B001.txt", ", line 3, column 8: NUL byte")
    assert "binary data" in message


@pytest.mark.parametrize("meta", [False, True])
@pytest.mark.parametrize("kind", ["directory", "dangling link", "link loop", "link to /dev/zero", "fifo"])
def test_not_a_regular_file(tmp_path: Path, kind: str, meta: bool) -> None:
    kin = make_task(tmp_path)
    path = tmp_path / "Suturing" / "meta_file_Suturing.txt" if meta else kin / "Suturing_C002.txt"
    path.unlink()
    if kind == "directory":
        path.mkdir()
    elif kind == "dangling link":
        path.symlink_to(tmp_path / "nowhere.txt")
    elif kind == "link loop":
        path.symlink_to(path)
    elif kind == "link to /dev/zero":
        path.symlink_to("/dev/zero")
    else:
        os.mkfifo(path)  # opening it must neither hang nor wait for a writer
    expected = {"directory": "is a directory", "dangling link": "dangling symbolic link",
                "link loop": "symbolic link loop", "link to /dev/zero": "is a character device",
                "fifo": "is a named pipe"}[kind]
    start = time.perf_counter()
    message = _raises(tmp_path, path.name, f": {expected}")
    assert "line" not in message.split(path.name)[1]  # a whole-file problem: no line to name
    assert time.perf_counter() - start < 5


def test_regular_file_behind_a_link_loads(tmp_path: Path) -> None:
    kin = make_task(tmp_path)
    target = tmp_path / "elsewhere.txt"
    (kin / "Suturing_C002.txt").rename(target)
    (kin / "Suturing_C002.txt").symlink_to(target)
    assert len(load_task(tmp_path, "Suturing")[1]) == 15


def test_size_cap(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    kin = make_task(tmp_path)
    size = (kin / "Suturing_C002.txt").stat().st_size
    monkeypatch.setattr(loader, "MAX_TRIAL_BYTES", size - 1)
    with pytest.raises(KinematicsError, match=r"Suturing_C002\.txt: larger than the .* MiB limit"):
        load_task(tmp_path, "Suturing")
    monkeypatch.setattr(loader, "MAX_TRIAL_BYTES", size)
    assert len(load_task(tmp_path, "Suturing")) == 3


@pytest.mark.parametrize(("column", "token", "name"), [
    (39, "10.5", "psm_left.position.x"),             # |position| > 10 m
    (1, "-1e308", "master_left.position.x"),
    (51, "100.01", "psm_left.linear_velocity.x"),    # |velocity| > 100 m/s
    (4, "1.7", "master_left.rotation.r11"),
    (74, "-2000", "psm_right.angular_velocity.y"),
    (76, "90", "psm_right.gripper"),                 # degrees where radians belong
])
def test_absurd_magnitude(tmp_path: Path, column: int, token: str, name: str) -> None:
    kin = make_task(tmp_path)
    replace_line(kin / "Suturing_C002.txt", 6, _row(**{f"c{column}": token}))
    message = _raises(tmp_path, "Suturing_C002.txt", f", line 6, column {column} ({name}): |{token}|")
    assert "physical bound" in message


def test_values_inside_the_bounds_load(tmp_path: Path) -> None:
    kin = make_task(tmp_path)
    replace_line(kin / "Suturing_C002.txt", 6, _row(c39="-9.99", c51="99", c4="1.2", c76="6"))
    assert load_task(tmp_path, "Suturing")[1].frames[5, 38] == -9.99


@pytest.mark.parametrize(("token", "what"), [
    ("1_000", "is not a number (plain ASCII digits only"),
    ("\u0661\u0662", "is not a number (plain ASCII digits only"),   # Arabic-Indic digits: float() takes them
    ("\uff11.5", "is not a number (plain ASCII digits only"),       # fullwidth digit
    ("0x10", "is not a number"),
    ("1e999", "overflows to infinity"),
])
def test_number_spellings_name_the_line(tmp_path: Path, token: str, what: str) -> None:
    kin = make_task(tmp_path)
    replace_line(kin / "Suturing_E001.txt", 8, _row(c12=token))
    _raises(tmp_path, "Suturing_E001.txt", f", line 8, column 12: {token!r} {what}")


@pytest.mark.parametrize(("fields", "where"), [
    ("I nan 2 2 2 2 2 3", ", line 2, column 3: GRS value 'nan' is not a number"),
    ("I inf 2 2 2 2 2 3", ", line 2, column 3: GRS value 'inf' is not a number"),
    ("I -1e9 2 2 2 2 2 3", ", line 2, column 3: GRS value -1e9 is outside the GRS scale"),
    ("I 31 2 2 2 2 2 3", ", line 2, column 3: GRS value 31 is outside the GRS scale 6..30"),
    ("I 1e400 2 2 2 2 2 3", ", line 2, column 3: GRS value '1e400' overflows"),
    ("I 1_0 2 2 2 2 2 3", ", line 2, column 3: GRS value '1_0' is not a number"),
    ("I 12 2 2 0 2 2 3", ", line 2, column 6: GRS item 0 is outside the GRS scale"),
    ("I 12 2 2 2 2 2 6", ", line 2, column 9: GRS item 6 is outside the GRS scale"),
    ("i 12 2 2 2 2 2 3", ", line 2: skill 'i' is not one of N/I/E"),
])
def test_meta_values_out_of_range(tmp_path: Path, fields: str, where: str) -> None:
    make_task(tmp_path)
    row = "Suturing_C002\t" + fields.replace(" ", "\t")
    replace_line(tmp_path / "Suturing" / "meta_file_Suturing.txt", 2, row)
    _raises(tmp_path, "meta_file_Suturing.txt", where)


def test_meta_trial_name_with_non_ascii_digits(tmp_path: Path) -> None:
    make_task(tmp_path)
    row = "Suturing_C\u0660\u0660\u0662\tI\t12\t2\t2\t2\t2\t2\t3"  # '\d' alone would accept it
    replace_line(tmp_path / "Suturing" / "meta_file_Suturing.txt", 2, row)
    _raises(tmp_path, "meta_file_Suturing.txt", ", line 2: trial name 'Suturing_C\u0660")


@pytest.mark.parametrize("content", ["", "\n \n\t\n"])
def test_empty_meta_file(tmp_path: Path, content: str) -> None:
    make_task(tmp_path)
    (tmp_path / "Suturing" / "meta_file_Suturing.txt").write_text(content)
    _raises(tmp_path, "meta_file_Suturing.txt", ": empty meta file")


def test_readers_take_str_paths(tmp_path: Path) -> None:
    kin = make_task(tmp_path)
    assert read_kinematics(str(kin / "Suturing_B001.txt")).shape == (12, N_COLUMNS)
    assert list(read_meta(str(tmp_path / "Suturing" / "meta_file_Suturing.txt"), "Suturing")) == [
        "Suturing_B001", "Suturing_C002", "Suturing_E001"]


def test_synthetic_too_short_is_a_kinematics_error() -> None:
    with pytest.raises(KinematicsError, match="shorter than min_length"):
        load_or_synthesize(None, min_length=10**9)
