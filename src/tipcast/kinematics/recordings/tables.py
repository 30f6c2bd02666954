"""Readers of tables: delimited text (comma, tab, semicolon or whitespace; with or without a header) and
Parquet, turned into arm ``Track`` s by a ``Mapping``.

Parsing is pyarrow's (multi-threaded C++, correctly rounded floats); whitespace-separated text is
normalised to single spaces first, since pyarrow's reader has no "any run of blanks" delimiter. pyarrow's
errors name no row, so on a parse error a slow line scan (written here) names the first bad line.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq

from tipcast.kinematics.recordings.mapping import ONE_ARM, ArmColumns, Column, Mapping, auto_arms, auto_time
from tipcast.kinematics.recordings.recording import RecordingError, Track, unit_factor

TEXT_SUFFIXES = (".csv", ".tsv", ".txt", ".dat")
PARQUET_SUFFIXES = (".parquet", ".pq")
_BLANKS = re.compile(rb"[ \t]+")
_EDGE_BLANKS = re.compile(rb"(?m)^ |(?<=\S) (?=\r?$)")
_FLOAT = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|[+-]?(nan|inf)", re.IGNORECASE)


class Table:
    """Named float64 columns of one file (``names`` in file order) and the line of its first data row."""

    def __init__(self, path: Path, names: list[str], table: pa.Table | None, first_row: int, kind: str):
        self.path, self.names, self._table, self.first_row, self.kind = path, names, table, first_row, kind

    def resolve(self, col: Column) -> str:
        if isinstance(col, int):
            if col > len(self.names):
                raise RecordingError(f"{self.path}: column {col} requested but the file has "
                                     f"{len(self.names)} columns")
            return self.names[col - 1]
        if col not in self.names:
            raise RecordingError(f"{self.path}: missing column {col!r} (columns: "
                                 f"{', '.join(self.names[:12])}{'...' if len(self.names) > 12 else ''})")
        return col

    def column(self, col: Column) -> np.ndarray:
        name = self.resolve(col)
        data = self._table.column(name)
        try:
            return data.cast(pa.float64()).to_numpy(zero_copy_only=False)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as e:
            raise RecordingError(f"{self.path}: column {name!r} is not numeric ({data.type}): {e}") from None

    def rows(self, n: int) -> np.ndarray:
        return self.first_row + np.arange(n)


def _first_line(data: bytes) -> str:
    line = data.split(b"\n", 1)[0].rstrip(b"\r")
    return line.decode("utf-8", errors="replace").lstrip("\ufeff")


def _delimiter(mapping: Mapping, line: str) -> str:
    if mapping.delimiter != "auto":
        return mapping.delimiter
    for d in (",", "\t", ";"):
        if d in line:
            return d
    return "whitespace"


def _split(line: str, delim: str) -> list[str]:
    return line.split() if delim == "whitespace" else [c.strip() for c in line.split(delim)]


def _scan(path: Path, data: bytes, delim: str, width: int, skip: int, error: str) -> RecordingError:
    """The first line that is not ``width`` numbers (pyarrow's errors name no line)."""
    for lineno, raw in enumerate(data.decode("utf-8", errors="replace").splitlines(), start=1):
        if lineno <= skip or not raw.strip():
            continue
        tokens = _split(raw, delim)
        if len(tokens) != width:
            return RecordingError(f"{path}, line {lineno}: expected {width} columns, got {len(tokens)}")
        for c, tok in enumerate(tokens, start=1):
            if not _FLOAT.fullmatch(tok):
                return RecordingError(f"{path}, line {lineno}, column {c}: {tok!r} is not a number")
    return RecordingError(f"{path}: cannot be read as a table ({error})")


def read_text(path: Path, mapping: Mapping) -> Table:
    try:
        data = path.read_bytes()
    except OSError as e:
        raise RecordingError(f"{path}: cannot read: {e.strerror}") from None
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    if not data.strip():
        raise RecordingError(f"{path}: empty file")
    line = _first_line(data)
    delim = _delimiter(mapping, line)
    tokens = _split(line, delim)
    header = mapping.header if mapping.header is not None else not all(_FLOAT.fullmatch(t) for t in tokens)
    names = [t.strip('"') for t in tokens] if header else [str(i) for i in range(1, len(tokens) + 1)]
    if delim == "whitespace":  # one space between fields, none at the line ends
        data = _EDGE_BLANKS.sub(b"", _BLANKS.sub(b" ", data))
    sep = " " if delim == "whitespace" else delim
    read = pcsv.ReadOptions(column_names=names, skip_rows=1 if header else 0, use_threads=True)
    conv = pcsv.ConvertOptions(column_types=dict.fromkeys(names, pa.float64()),
                               null_values=["", "NaN", "nan", "NA", "null"], strings_can_be_null=False)
    try:
        table = pcsv.read_csv(pa.BufferReader(data), read_options=read,
                              parse_options=pcsv.ParseOptions(delimiter=sep), convert_options=conv)
    except pa.ArrowInvalid as e:
        raise _scan(path, data, delim if delim != "whitespace" else "whitespace", len(names),
                    1 if header else 0, str(e)) from None
    if table.num_rows == 0:
        raise RecordingError(f"{path}: empty file (a header and no rows)")
    return Table(path, names, table, 2 if header else 1, "line")


def read_parquet(path: Path) -> Table:
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as e:
        raise RecordingError(f"{path}: not a readable Parquet file: {e}") from None
    if table.num_rows == 0:
        raise RecordingError(f"{path}: empty file (no rows)")
    return Table(path, table.column_names, table, 1, "row")


def read_table(path: Path, mapping: Mapping) -> Table:
    return read_parquet(path) if path.suffix.lower() in PARQUET_SUFFIXES else read_text(path, mapping)


def _arm_fields(table: Table, cols: ArmColumns, scale: float) -> dict[str, np.ndarray]:
    fields = {"position": np.column_stack([table.column(c) for c in cols.position]) * scale}
    for name, cs in cols.optional.items():
        values = np.column_stack([table.column(c) for c in cs])
        if name == "linear_velocity":
            values = values * scale
        fields[name] = values
    return fields


def table_tracks(table: Table, mapping: Mapping, arm: str | None = None) -> dict[str, Track]:
    """The arm tracks of one table: all arms of the mapping (or of the header), or the one ``arm`` of a
    per-arm file (its columns under ``ONE_ARM``)."""
    where = str(table.path)
    one_arm = arm is not None
    arms = {a: c for a, c in mapping.arms.items() if (a == ONE_ARM) == one_arm}
    if not arms or (mapping.time is None and table.kind == "line" and table.first_row == 1):
        if table.kind == "line" and table.first_row == 1:  # no header: nothing to read names from
            raise RecordingError(f"{where}: no header line; name the columns by 1-based index, e.g. "
                                 f"--time 1 {'--position 2,3,4' if one_arm else '--arm PSM1=2,3,4'}")
        arms = auto_arms(table.names, where, one_arm)
    time = mapping.time if mapping.time is not None else auto_time(table.names, where)
    t = table.column(time) * unit_factor(mapping.time_unit, "time", where)
    scale = unit_factor(mapping.position_unit, "length", where)
    rows = table.rows(len(t))
    return {(arm if a == ONE_ARM else a): Track(t=t, fields=_arm_fields(table, c, scale), source=where,
                                                 rows=rows, row_word=table.kind)
            for a, c in arms.items()}
