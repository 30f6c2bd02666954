"""Loader for the original JIGSAWS release layout, for any task folder.

Layout (``<task>`` is e.g. ``Knot_Tying``, ``Suturing``, ``Needle_Passing``)::

    <root>/<task>/meta_file_<task>.txt                          trial, skill, GRS total, 6 GRS items
    <root>/<task>/kinematics/AllGestures/<task>_<U><NNN>.txt    76 columns, no header, 30 Hz, metres

Every bad input raises one ``KinematicsError`` naming the file, the 1-based line and, where it applies,
the column: a file that is not a regular file (directory, dangling link, link loop, device), too big,
not UTF-8 (a UTF-8 byte-order mark is dropped), a malformed number, a wrong width, a non-finite value,
or a value beyond a physical bound (``schema.PHYSICAL_BOUNDS``). Parsing goes through ``np.loadtxt``
(fast, C); only when its result is wrong a slow line-by-line scan runs to name the exact line and
column, so the common case stays fast and the error case stays precise.
"""

from __future__ import annotations

import codecs
import errno
import io
import logging
import math
import os
import re
import stat
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tipcast.kinematics.schema import FRAME_RATE_HZ, N_COLUMNS, PHYSICAL_BOUNDS, column_bounds, column_names
from tipcast.kinematics.trial import Trial

log = logging.getLogger(__name__)

SKILLS = ("N", "I", "E")  # novice, intermediate, expert (self-reported, as in the meta file)
N_GRS_ITEMS = 6
GRS_ITEM_RANGE = (1.0, 5.0)  # each GRS item is scored 1..5 (JIGSAWS readme) ...
GRS_TOTAL_RANGE = (N_GRS_ITEMS * GRS_ITEM_RANGE[0], N_GRS_ITEMS * GRS_ITEM_RANGE[1])  # ... so 6..30

# Size caps: a link to /dev/zero or a huge stray file must fail at once, not exhaust memory.
MAX_TRIAL_BYTES = 64 * 2**20  # ~14x the largest JIGSAWS trial (Knot_Tying_G004.txt, 4.7 MB)
MAX_META_BYTES = 2**20        # a meta file is a few dozen short lines

# A plain ASCII decimal number. float() also takes '1_000' and non-ASCII digits ('١٢') that np.loadtxt
# rejects; the slow scan must reject exactly what the fast path rejects, or it could not name the line.
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?", re.ASCII)
_NON_FINITE = re.compile(r"[+-]?(nan|inf|infinity)", re.IGNORECASE)
_BOUNDS = column_bounds()
_COLUMN_NAMES = column_names()
_FILE_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
               (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a named pipe"), (stat.S_ISSOCK, "a socket"))


class KinematicsError(ValueError):
    """Bad kinematics input; the message names the file and, where it applies, the line and column."""


@dataclass(frozen=True)
class MetaEntry:
    """One row of ``meta_file_<task>.txt``."""

    name: str
    skill: str
    grs: float
    grs_items: tuple[float, ...]
    line: int  # 1-based line number in the meta file (for error messages)


def _trial_name_pattern(task: str) -> re.Pattern[str]:
    # e.g. Knot_Tying_B001 -> user "B", repetition "001" (ASCII: '\d' would also match '٠٠١')
    return re.compile(rf"^{re.escape(task)}_([A-Z])(\d{{3}})$", re.ASCII)


# --------------------------------------------------------------------------------------------------
# Reading a file safely (by hand: Path.read_text follows a link to /dev/zero until memory runs out,
# blocks on a FIFO, and reports a bad byte without the file or the line)
# --------------------------------------------------------------------------------------------------


def _open_error(path: Path, what: str, e: OSError) -> KinematicsError:
    if e.errno == errno.ENOENT and path.is_symlink():
        return KinematicsError(f"{path}: dangling symbolic link (to {os.readlink(path)}); expected a {what}")
    if e.errno == errno.ENOENT:
        return KinematicsError(f"{path}: {what} not found")
    if e.errno == errno.ELOOP:
        return KinematicsError(f"{path}: symbolic link loop; expected a {what}")
    return KinematicsError(f"{path}: cannot open the {what}: {e.strerror}")


def _read_regular_file(path: Path, what: str, max_bytes: int) -> bytes:
    """The bytes of ``path`` if it is (a link to) a regular file of at most ``max_bytes``."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # O_NONBLOCK: opening a FIFO must not hang
    except OSError as e:
        raise _open_error(path, what, e) from None
    try:  # fstat the opened file, not the path: no window for a swap between check and read
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            kind = next((name for test, name in _FILE_KINDS if test(mode)), "not a regular file")
            raise KinematicsError(f"{path}: is {kind}, expected a {what} (a regular file)")
    except BaseException:
        os.close(fd)
        raise
    with open(fd, "rb") as f:  # closes fd
        data = f.read(max_bytes + 1)  # +1: a file that grew past the cap is still caught
    if len(data) > max_bytes:
        raise KinematicsError(f"{path}: larger than the {max_bytes / 2**20:g} MiB limit for a {what}")
    return data


def _line_col(data: bytes, offset: int) -> tuple[int, int]:
    """1-based line and byte column of ``data[offset]`` (line ends as in universal newlines)."""
    breaks = list(re.finditer(rb"\r\n?|\n", data[:offset]))
    start = breaks[-1].end() if breaks else 0
    return len(breaks) + 1, offset - start + 1


def _looks_utf16(data: bytes) -> bool:
    # ASCII text in UTF-16 has a NUL in every other byte, all on the same side.
    sample = data[:512]
    even, odd = sample[0::2].count(0), sample[1::2].count(0)
    half = len(sample) / 2
    return max(even, odd) > 0.4 * half and min(even, odd) < 0.1 * half


def _decode_utf8(path: Path, data: bytes) -> str:
    """Strict UTF-8 (a leading UTF-8 byte-order mark is dropped); else name the encoding and position."""
    if data.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        raise KinematicsError(f"{path}, line 1: UTF-16 text (byte-order mark {data[:2].hex(' ')}), "
                              "not UTF-8; save the file as UTF-8 or ASCII")
    nul = data.find(b"\0")
    if nul >= 0:  # NUL is valid UTF-8, but no text file has one
        kind = "UTF-16 text without a byte-order mark" if _looks_utf16(data) else "binary data"
        line, col = _line_col(data, nul)
        raise KinematicsError(f"{path}, line {line}, column {col}: NUL byte; this is {kind}, not UTF-8 text")
    skip = len(codecs.BOM_UTF8) if data.startswith(codecs.BOM_UTF8) else 0
    try:
        return data[skip:].decode("utf-8")
    except UnicodeDecodeError as e:
        offset = skip + e.start
        line, col = _line_col(data, offset)
        raise KinematicsError(f"{path}, line {line}, column {col}: byte 0x{data[offset]:02x} is not UTF-8 "
                              "(latin-1 or another legacy encoding?); save the file as UTF-8") from None


def read_text_file(path: Path, what: str, max_bytes: int) -> str:
    """The text of a regular UTF-8 file of at most ``max_bytes``; any problem is a KinematicsError."""
    return _decode_utf8(path, _read_regular_file(path, what, max_bytes))


def _lines(text: str) -> Iterator[tuple[int, str]]:
    """(1-based line number, line), split as np.loadtxt and a text-mode file do (\\n, \\r\\n, \\r)."""
    return enumerate(io.StringIO(text, newline=None), start=1)


# --------------------------------------------------------------------------------------------------
# The meta file
# --------------------------------------------------------------------------------------------------


def _number(token: str, where: str, what: str) -> float:
    """A plain finite decimal number, or a KinematicsError ``where: what 'token' is not a number``."""
    if not _NUMBER.fullmatch(token):
        hint = " (plain ASCII digits only, no '_')" if "_" in token or not token.isascii() else ""
        raise KinematicsError(f"{where}: {what}{token!r} is not a number{hint}")
    value = float(token)
    if not math.isfinite(value):
        raise KinematicsError(f"{where}: {what}{token!r} overflows to infinity")
    return value


def _meta_entry(path: Path, lineno: int, raw: str, task: str) -> MetaEntry:
    tokens = raw.split()
    where = f"{path}, line {lineno}"
    if len(tokens) != 3 + N_GRS_ITEMS:
        raise KinematicsError(f"{where}: expected {3 + N_GRS_ITEMS} fields (name, skill, GRS, "
                              f"{N_GRS_ITEMS} GRS items), got {len(tokens)}: {raw.strip()!r}")
    name, skill, *scores = tokens
    if not _trial_name_pattern(task).match(name):
        raise KinematicsError(f"{where}: trial name {name!r} does not match {task}_<U><NNN>")
    if skill not in SKILLS:
        raise KinematicsError(f"{where}: skill {skill!r} is not one of {'/'.join(SKILLS)}")
    values = []
    for column, token in enumerate(scores, start=3):
        total = column == 3
        what = "GRS value" if total else "GRS item"
        value = _number(token, f"{where}, column {column}", what + " ")
        low, high = GRS_TOTAL_RANGE if total else GRS_ITEM_RANGE
        if not low <= value <= high:
            raise KinematicsError(f"{where}, column {column}: {what} {token} is outside the GRS scale "
                                  f"{low:g}..{high:g} ({N_GRS_ITEMS} items of {GRS_ITEM_RANGE[0]:g}.."
                                  f"{GRS_ITEM_RANGE[1]:g})")
        values.append(value)
    return MetaEntry(name, skill, values[0], tuple(values[1:]), lineno)


def read_meta(path: Path | str, task: str) -> dict[str, MetaEntry]:
    """Parse a JIGSAWS meta file: ``name skill grs item1..item6`` per line, tab or space separated."""
    path = Path(path)
    entries: dict[str, MetaEntry] = {}
    for lineno, raw in _lines(read_text_file(path, "meta file", MAX_META_BYTES)):
        if not raw.split():
            continue  # blank lines carry no trial
        entry = _meta_entry(path, lineno, raw, task)
        if entry.name in entries:
            raise KinematicsError(f"{path}, line {lineno}: trial {entry.name} listed twice "
                                  f"(first on line {entries[entry.name].line})")
        entries[entry.name] = entry
    if not entries:
        raise KinematicsError(f"{path}: empty meta file (no trial rows 'name skill GRS "
                              f"item1..item{N_GRS_ITEMS}')")
    return entries


# --------------------------------------------------------------------------------------------------
# Kinematics files
# --------------------------------------------------------------------------------------------------


def _check_value(where: str, column: int, token: str) -> None:
    """One token of a kinematics line: a plain finite number within its column's physical bound."""
    if _NON_FINITE.fullmatch(token):
        raise KinematicsError(f"{where}, column {column}: non-finite value {token!r}")
    value = _number(token, f"{where}, column {column}", "")
    name = _COLUMN_NAMES[column - 1]
    if abs(value) > _BOUNDS[column - 1]:
        unit = PHYSICAL_BOUNDS[name.split(".")[1]][1]
        raise KinematicsError(f"{where}, column {column} ({name}): |{token}| is beyond the physical bound "
                              f"{_BOUNDS[column - 1]:g}{' ' + unit if unit else ''}")


def _scan_for_error(path: Path, text: str, fast_error: str) -> None:
    """Slow path: find the first bad line of ``text`` (read from ``path``) and raise a KinematicsError."""
    for lineno, raw in _lines(text):
        tokens = raw.split()
        if not tokens:
            continue
        if len(tokens) != N_COLUMNS:
            raise KinematicsError(f"{path}, line {lineno}: expected {N_COLUMNS} columns, got {len(tokens)}")
        for column, token in enumerate(tokens, start=1):
            _check_value(f"{path}, line {lineno}", column, token)
    # Not reached for any input we know of: the scan rejects everything np.loadtxt rejects.
    raise KinematicsError(f"{path}: could not be parsed as {N_COLUMNS} numeric columns ({fast_error})")


def read_kinematics(path: Path | str) -> np.ndarray:
    """Read one kinematics file into a T x 76 float64 array; raise KinematicsError on any bad line."""
    path = Path(path)
    text = read_text_file(path, "trial file", MAX_TRIAL_BYTES)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": checked below
            frames = np.loadtxt(io.StringIO(text, newline=None), dtype=np.float64, ndmin=2, comments=None)
    except ValueError as e:
        _scan_for_error(path, text, str(e))
        raise AssertionError("unreachable") from e
    if frames.shape[0] == 0:
        raise KinematicsError(f"{path}: empty trial (no data lines)")
    # `<=` is False for NaN, so this one test also catches non-finite values.
    if frames.shape[1] != N_COLUMNS or not (np.abs(frames) <= _BOUNDS).all():
        _scan_for_error(path, text, f"shape {frames.shape}")
    return frames


# --------------------------------------------------------------------------------------------------
# A task folder
# --------------------------------------------------------------------------------------------------


def _task_paths(root: Path, task: str) -> tuple[Path, Path]:
    """(kinematics folder, meta file) of ``<root>/<task>``, checked to exist."""
    task_dir = root / task
    if not root.is_dir():
        raise KinematicsError(f"{root}: dataset root folder not found")
    if not task_dir.is_dir():
        raise KinematicsError(f"{task_dir}: task folder not found (expected <root>/{task})")
    kin_dir = task_dir / "kinematics" / "AllGestures"
    if not kin_dir.is_dir():
        raise KinematicsError(f"{kin_dir}: kinematics folder not found")
    meta_path = task_dir / f"meta_file_{task}.txt"
    if not os.path.lexists(meta_path):  # a dangling link or a directory is named by read_meta
        raise KinematicsError(f"{meta_path}: meta file not found")
    return kin_dir, meta_path


def _trial_files(kin_dir: Path, task: str) -> dict[str, Path]:
    pattern = _trial_name_pattern(task)
    files: dict[str, Path] = {}
    for path in sorted(kin_dir.glob(f"{task}_*.txt")):
        if not pattern.match(path.stem):
            raise KinematicsError(f"{path}: file name does not match {task}_<U><NNN>.txt")
        files[path.stem] = path
    if not files:
        raise KinematicsError(f"{kin_dir}: no trials ({task}_<U><NNN>.txt files) found")
    return files


def _load_trial(path: Path, task: str, entry: MetaEntry | None, min_length: int, meta_path: Path) -> Trial:
    frames = read_kinematics(path)
    if len(frames) < min_length:
        raise KinematicsError(f"{path}: trial has {len(frames)} frames (lines 1-{len(frames)}), "
                              f"fewer than the minimum length {min_length}")
    if entry is None:
        log.warning("%s: trial %s is not listed in %s; loading it without skill/GRS",
                    path, path.stem, meta_path)
    user = _trial_name_pattern(task).match(path.stem).group(1)  # type: ignore[union-attr]  # checked
    return Trial(
        name=path.stem, task=task, user=user, frames=frames,
        skill=entry.skill if entry else "", grs=entry.grs if entry else None,
        grs_items=entry.grs_items if entry else None, rate_hz=FRAME_RATE_HZ, source=str(path),
    )


def load_task(root: Path | str, task: str = "Knot_Tying", min_length: int = 1) -> list[Trial]:
    """Load every trial of one task from the original JIGSAWS layout, sorted by trial name.

    Skill and GRS come from the meta file. A kinematics file that the meta file does not list is still
    loaded (skill ``""``, grs ``None``) with a logged warning; a meta entry without its file is an error.
    ``min_length``: trials with fewer frames raise (a model window passes its own length).
    """
    kin_dir, meta_path = _task_paths(Path(root), task)
    meta = read_meta(meta_path, task)
    files = _trial_files(kin_dir, task)
    for name, entry in meta.items():
        if name not in files:
            raise KinematicsError(f"{meta_path}, line {entry.line}: trial {name} is listed but "
                                  f"{kin_dir / (name + '.txt')} does not exist")
    return [_load_trial(files[name], task, meta.get(name), min_length, meta_path) for name in sorted(files)]
