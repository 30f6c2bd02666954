"""The imported dataset on disk: one Parquet file per trial segment plus ``manifest.json``.

Layout of ``DIR`` (written by ``tipcast import``, read by every ``--data DIR``)::

    DIR/manifest.json
    DIR/trials/<name>.parquet    column ``t`` (s) and the present ones of tipcast's 76 column names
                                 (``psm_left.position.x`` ... in metres, m/s, rad, as ``kinematics.schema``)

The manifest (``format: "tipcast-dataset"``, ``version: 1``) holds ``rate_hz``, ``units``, ``pause_s``,
``users``, ``tasks``, ``arms`` (source name -> block), ``trials`` (name, trial, segment, user, task,
source, ticks, t0_s, file), ``pauses`` (trial, start_s, end_s), ``problems`` (reordered, duplicates,
dropped segments, notes), ``derived`` (columns computed, e.g. a causal velocity), ``source`` (path, sha256
of its files) and ``mapping`` (the mapping used). Absent columns read back as 0 (a missing PSM copies the
other, as ``grid.segment_trial``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from tipcast.kinematics.recordings.grid import Segment, segment_trial
from tipcast.kinematics.recordings.recording import RecordingError, listed
from tipcast.kinematics.schema import ARMS, FIELDS, column_names
from tipcast.kinematics.schema import field as column_slice
from tipcast.kinematics.trial import Trial

MANIFEST = "manifest.json"
FORMAT, VERSION = "tipcast-dataset", 1
UNITS = {"t": "s", "position": "m", "linear_velocity": "m/s", "rotation": "", "angular_velocity": "rad/s",
         "gripper": "rad"}
_NAMES = column_names()


def block_columns(block: str, name: str) -> list[str]:
    return _NAMES[column_slice(block, name)]


def is_dataset(path: Path | str) -> bool:
    return (Path(path) / MANIFEST).is_file()


def segment_entry(seg: Segment) -> dict[str, Any]:
    """The manifest's entry of one segment."""
    return {"name": seg.name, "trial": seg.trial, "segment": seg.index + 1, "user": seg.user,
            "task": seg.task, "skill": seg.skill, "grs": seg.grs, "source": seg.source, "ticks": len(seg.t),
            "t0_s": float(seg.t[0]), "file": f"trials/{seg.name}.parquet"}


def write_segment(out: Path, seg: Segment, rows: int = 1 << 18) -> None:
    """One segment's Parquet file, ``rows`` ticks per row group (an hour at 1 kHz is never copied whole)."""
    names = ["t"] + [c for (block, name) in sorted(seg.columns) for c in block_columns(block, name)]
    (out / "trials").mkdir(parents=True, exist_ok=True)
    writer = None
    for start in range(0, len(seg.t), rows):
        sl = slice(start, start + rows)
        arrays = [pa.array(seg.t[sl])]
        for key in sorted(seg.columns):
            values = seg.columns[key][sl]
            arrays += [pa.array(np.ascontiguousarray(values[:, j])) for j in range(values.shape[1])]
        table = pa.Table.from_arrays(arrays, names=names)
        if writer is None:
            writer = pq.ParquetWriter(out / segment_entry(seg)["file"], table.schema)
        writer.write_table(table)
    if writer is not None:
        writer.close()


def write_manifest(out: Path, manifest: dict[str, Any]) -> None:
    doc = {"format": FORMAT, "version": VERSION, "units": UNITS, **manifest}
    (out / MANIFEST).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


#: a manifest is a few MB even for thousands of trials; one larger is not one (and is not read whole)
MAX_MANIFEST_BYTES = 64 << 20
_Name = Field(min_length=1, max_length=200)


class _Schema(BaseModel):
    # strict: a string is not a number; keys not named here are kept (a newer writer may add fields)
    model_config = ConfigDict(strict=True, extra="allow")


class TrialEntry(_Schema):
    """What the reader needs of one ``trials`` entry (``segment_entry`` writes more)."""

    name: str = _Name
    user: str = Field(max_length=200)
    task: str = _Name
    ticks: int = Field(ge=1)
    file: str = _Name
    skill: str = ""
    grs: float | None = Field(default=None, allow_inf_nan=False)


class SplitEntry(_Schema):
    """The optional ``split``: test and validation users (the rest train unless ``train`` names them)."""

    model_config = ConfigDict(strict=True, extra="forbid")
    test: list[str] = Field(min_length=1)
    val: list[str] = Field(min_length=1)
    train: list[str] | None = None


class Manifest(_Schema):
    format: str
    version: int
    rate_hz: float = Field(gt=0, le=1e6, allow_inf_nan=False)
    trials: list[TrialEntry]
    split: SplitEntry | None = None


def _first_problem(exc: ValidationError) -> str:
    err = exc.errors()[0]
    where = ".".join(str(x) for x in err["loc"]) or "top level"
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{where}: {err['msg']}{more}"


def read_manifest(root: Path) -> dict[str, Any]:
    """``root``'s manifest, validated (``Manifest``): any bad file is one RecordingError line naming it."""
    path = root / MANIFEST
    try:
        if path.stat().st_size > MAX_MANIFEST_BYTES:
            raise RecordingError(f"{path}: {path.stat().st_size} bytes, larger than any manifest")
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise RecordingError(f"{path}: not a readable manifest ({type(e).__name__}: {e})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or not isinstance(doc.get("trials"), list):
        raise RecordingError(f"{path}: not a {FORMAT} manifest (written by `tipcast import`)")
    if doc.get("version") != VERSION:
        raise RecordingError(f"{path}: dataset version {doc.get('version')!r}; this tipcast reads {VERSION}")
    try:
        Manifest.model_validate(doc)
    except ValidationError as e:
        raise RecordingError(f"{path}: not a usable manifest: {_first_problem(e)}") from None
    _check_files(doc, path)
    return doc


def _check_files(doc: dict[str, Any], path: Path) -> None:
    """Trial files stay inside the dataset folder (a forged ``../../etc/passwd`` is refused), names unique."""
    seen: set[str] = set()
    for i, entry in enumerate(doc["trials"]):
        rel = Path(entry["file"])
        if rel.is_absolute() or ".." in rel.parts:
            raise RecordingError(f"{path}: trials.{i}.file {entry['file']!r} is outside the dataset folder")
        if entry["name"] in seen:
            raise RecordingError(f"{path}: trials.{i}: trial {entry['name']!r} listed twice")
        seen.add(entry["name"])


def manifest_split(root: Path | str) -> dict[str, list[str]] | None:
    """The manifest's ``split`` (test, val and maybe train users), or None when it has none."""
    split = read_manifest(Path(root)).get("split")
    return None if split is None else {k: list(v) for k, v in split.items() if v is not None}


def _numbers(table: pa.Table, names: list[str], path: Path) -> np.ndarray:
    """The columns ``names`` as (n, k) float64; a hand-edited file's text, null or NaN is one line."""
    for n in names:
        col = table.column(n)
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)) or col.null_count:
            nulls = " with nulls" if col.null_count else ""
            raise RecordingError(f"{path}: column {n} is {col.type}{nulls}, not numbers")
    values = np.column_stack([np.asarray(table.column(n).to_numpy(), dtype=float) for n in names])
    if not np.isfinite(values).all():
        raise RecordingError(f"{path}: column {names[0]}..: NaN or infinite values")
    return values


def _columns(table: pa.Table, path: Path) -> dict[tuple[str, str], np.ndarray]:
    present = set(table.column_names)
    cols = {}
    for block in ARMS:
        for name in FIELDS:
            names = block_columns(block, name)
            if all(n in present for n in names):
                cols[(block, name)] = _numbers(table, names, path)
            elif any(n in present for n in names):
                raise RecordingError(f"{path}: only some of the columns {names}")
    if ("psm_left", "position") not in cols and ("psm_right", "position") not in cols:
        raise RecordingError(f"{path}: no PSM position columns (psm_left.position.x ...)")
    return cols


def _pick_task(doc: dict[str, Any], task: str | None, root: Path) -> list[dict[str, Any]]:
    """The trials of ``task``; a dataset of one task serves any ``--task`` (its default names JIGSAWS')."""
    tasks = sorted({e["task"] for e in doc["trials"]})
    if task is None or task in tasks or len(tasks) == 1:
        return [e for e in doc["trials"] if task is None or len(tasks) == 1 or e["task"] == task]
    raise RecordingError(f"{root}: no trials of task {task!r} in this dataset (tasks: {listed(tasks)})")


def read_dataset(root: Path | str, task: str | None = None, min_length: int = 1) -> list[Trial]:
    """The ``Trial`` s of an imported dataset (of ``task``), sorted by name, at the manifest's rate."""
    root = Path(root)
    doc = read_manifest(root)
    trials = []
    for entry in _pick_task(doc, task, root):
        path = root / entry["file"]
        try:
            table = pq.read_table(path)
        except (OSError, pa.ArrowInvalid) as e:
            raise RecordingError(f"{path}: cannot read the trial ({e})") from None
        if table.num_rows != entry["ticks"]:
            raise RecordingError(f"{path}: {table.num_rows} rows, the manifest says {entry['ticks']}")
        if table.num_rows < min_length:
            raise RecordingError(f"{path}: trial has {table.num_rows} ticks, fewer than the minimum "
                                 f"length {min_length}")
        trials.append(segment_trial(entry["name"], entry["user"], entry["task"], float(doc["rate_hz"]),
                                    table.num_rows, _columns(table, path), str(path), entry.get("skill", ""),
                                    entry.get("grs")))
    return sorted(trials, key=lambda t: t.name)
