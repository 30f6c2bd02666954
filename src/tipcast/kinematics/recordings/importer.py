"""``SRC`` -> recordings -> the tick grid -> an imported dataset (``tipcast import``).

``SRC`` is a file or a folder: the JIGSAWS release layout (``<SRC>/<task>/kinematics/AllGestures``), a
ROS bag (a ROS 2 bag folder, ``.mcap``, ``.db3`` or ``.bag``), a table (``.csv``, ``.tsv``, ``.txt``,
``.dat``, ``.parquet``), or a folder of any of these (searched recursively, sorted). One file or bag is one
trial, unless ``mapping.files`` names a per-arm pattern (``{trial}_{arm}.csv``): then the files of one
trial are its arms, each on its own clock. The rate is the median interval pooled over every trial (so
all trials share it), unless given.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tipcast.kinematics.loader import load_task
from tipcast.kinematics.recordings.bag import is_bag, read_bag
from tipcast.kinematics.recordings.dataset import is_dataset, segment_entry, write_manifest, write_segment
from tipcast.kinematics.recordings.grid import GridReport, Segment, grid, median_rate
from tipcast.kinematics.recordings.mapping import Mapping
from tipcast.kinematics.recordings.names import names_from_path
from tipcast.kinematics.recordings.recording import Recording, RecordingError, Track, clean, listed
from tipcast.kinematics.recordings.tables import PARQUET_SUFFIXES, TEXT_SUFFIXES, read_table, table_tracks
from tipcast.kinematics.recordings.trials import parse_trials_by, trials_of
from tipcast.kinematics.schema import FIELDS
from tipcast.kinematics.schema import field as column_slice

JIGSAWS_ARMS = {"MTML": "master_left", "MTMR": "master_right", "PSM2": "psm_left", "PSM1": "psm_right"}


@dataclass
class ImportOptions:
    mapping: Mapping = field(default_factory=Mapping)
    task: str | None = None
    user: str | None = None
    rate_hz: float | None = None
    pause_s: float | None = None
    trials_by: str | None = None  # several trials per file or bag: "gap:S" or "topic:NAME" (trials.py)
    split: dict[str, list[str]] | None = None  # the manifest's "split" ({"test": [...], "val": [...]})


def _is_jigsaws(src: Path) -> bool:
    return src.is_dir() and any(p.is_dir() for p in src.glob("*/kinematics/AllGestures"))


def _jigsaws(src: Path, task: str | None) -> Iterator[Recording]:
    for trial in load_task(src, task or "Knot_Tying"):
        t = np.arange(len(trial)) / trial.rate_hz
        arms = {arm: Track(t=t, fields={n: trial.frames[:, column_slice(block, n)] for n in FIELDS},
                           source=trial.source, row_word="line") for arm, block in JIGSAWS_ARMS.items()}
        yield Recording(trial.name, trial.user, trial.task, trial.source, arms, trial.skill, trial.grs)


def _sources(src: Path) -> list[Path]:
    if src.is_file() or is_bag(src):
        return [src]
    if not src.is_dir():
        raise RecordingError(f"{src}: source not found")
    bags = sorted(p for p in src.rglob("*") if is_bag(p) and not any(is_bag(q) for q in p.parents))
    inside = {q for b in bags if b.is_dir() for q in b.rglob("*")}
    tables = sorted(p for p in src.rglob("*") if p.is_file() and p not in inside and not is_bag(p)
                    and p.suffix.lower() in TEXT_SUFFIXES + PARQUET_SUFFIXES)
    found = bags + tables
    if not found:
        raise RecordingError(f"{src}: no recordings found (tables .csv/.tsv/.txt/.dat/.parquet, ROS bags)")
    return found


def read_recordings(src: Path, opts: ImportOptions) -> Iterator[Recording]:
    """Every trial of ``src`` (``opts.task``: only that task when names carry one, else its label)."""
    if is_dataset(src):
        raise RecordingError(f"{src}: already an imported tipcast dataset; pass it as --data")
    if _is_jigsaws(src):
        yield from _jigsaws(src, opts.task)
        return
    m = opts.mapping
    root = src if src.is_dir() else src.parent
    split = parse_trials_by(opts.trials_by)
    per_trial: dict[str, Recording] = {}
    for path in _sources(src):
        names = names_from_path(path, root, m.files or m.names, opts.user, opts.task)
        if opts.task is not None and names.task not in (opts.task, "Recording"):
            continue
        task = opts.task if names.task == "Recording" and opts.task else names.task
        if is_bag(path):
            tracks, notes = read_bag(path)
        else:
            if m.files is not None and names.arm is None:
                raise RecordingError(f"{path}: the per-arm pattern {m.files!r} has no {{arm}}")
            tracks, notes = table_tracks(read_table(path, m), m, names.arm), []
        rec = per_trial.setdefault(names.trial, Recording(names.trial, names.user, task, str(path), {}))
        for arm, tr in tracks.items():
            if arm in rec.arms:
                raise RecordingError(f"{path}: arm {arm} of trial {names.trial} also in "
                                     f"{rec.arms[arm].source}")
            rec.arms[arm] = tr
        rec.notes += notes
        if m.files is None:
            yield from trials_of(per_trial.pop(names.trial), split, path)
    for rec in per_trial.values():
        yield from trials_of(rec, split, Path(rec.source))


def source_hash(src: Path) -> str:
    h = hashlib.sha256()
    files = [src] if src.is_file() else sorted(p for p in src.rglob("*") if p.is_file())
    for p in files:
        h.update(str(p.relative_to(src) if p != src else p.name).encode())
        with open(p, "rb") as f:
            while chunk := f.read(1 << 22):
                h.update(chunk)
    return h.hexdigest()


def _report_dict(r: GridReport) -> dict[str, Any]:
    return {"trial": r.trial, "interval_median_s": r.interval_median_s, "interval_std_s": r.interval_std_s,
            "reordered": r.reordered, "duplicates": r.duplicates, "dropped_segments": r.dropped_segments,
            "pauses": len(r.pauses)}


def release_freed() -> None:
    """Hand the heap pages freed so far back to the OS (glibc's ``malloc_trim``). Why: a bag's thousands of
    ~1 MB chunk arrays, freed once decoded, leave glibc's heap fragmented, and it keeps those pages; on an
    hour of a two-arm bag at 1 kHz the peak resident size was 0.3 GiB above the memory in use. A no-op
    without glibc."""
    with contextlib.suppress(OSError, AttributeError):  # not glibc (macOS, musl): nothing to do
        ctypes.CDLL(None).malloc_trim(0)


def grid_all(recordings: list[Recording], opts: ImportOptions
             ) -> tuple[list[tuple[list[Segment], GridReport]], float]:
    """Each recording on the grid at one shared rate (pooled median unless ``opts.rate_hz``)."""
    if not recordings:
        raise RecordingError("no trials to import (check --task and the names pattern)")
    for rec in recordings:  # the errors ``clean`` names, before the rate needs the stamps
        for arm, tr in rec.arms.items():
            if len(tr.t) < 2 or not np.isfinite(tr.t).all():
                clean(tr, arm)
    rate = opts.rate_hz
    if rate is None:
        rate = median_rate([tr for rec in recordings for tr in rec.arms.values()])
    out = []
    release_freed()
    for rec in recordings:
        out.append(grid(rec, rate, opts.pause_s, consume=True))  # frees the raw samples arm by arm
        release_freed()
    return out, rate


def prepare(src: Path, opts: ImportOptions) -> tuple[list[Segment], dict[str, Any]]:
    """Every segment of ``src`` on the grid and the manifest describing them (nothing written)."""
    recordings = list(read_recordings(src, opts))
    gridded, rate = grid_all(recordings, opts)
    segments, pauses, reports, arms, derived, notes = [], [], [], {}, set(), []
    for rec, (segs, rep) in zip(recordings, gridded, strict=True):
        segments += segs
        pauses += [{"trial": rec.trial, "start_s": a, "end_s": b} for a, b in rep.pauses]
        reports.append(_report_dict(rep))
        arms.update(rep.arms)
        derived.update(rep.derived)
        notes += [f"{rec.trial}: {n}" for n in rec.notes]
    entries = [segment_entry(s) for s in segments]
    manifest = {
        "rate_hz": rate, "pause_s": gridded[0][1].pause_s,
        "users": sorted({e["user"] for e in entries}), "tasks": sorted({e["task"] for e in entries}),
        "arms": arms, "trials": entries, "pauses": pauses,
        "problems": {"reordered": sum(r["reordered"] for r in reports),
                     "duplicates": sum(r["duplicates"] for r in reports),
                     "dropped_segments": sum(r["dropped_segments"] for r in reports), "notes": notes},
        "per_trial": reports, "derived": sorted(derived),
        "source": {"path": str(src)},
        "mapping": opts.mapping.to_dict(), "options": {"task": opts.task, "user": opts.user,
                                                       "rate_hz": opts.rate_hz, "pause_s": opts.pause_s,
                                                       "trials_by": opts.trials_by},
    }
    if opts.split is not None:
        manifest["split"] = _checked_split(opts.split, manifest["users"])
    return segments, manifest


def _checked_split(split: dict[str, list[str]], users: list[str]) -> dict[str, list[str]]:
    """The split to write, its users among those imported (one line naming the first that is not)."""
    for part, option in (("test", "--test-users"), ("val", "--val-users")):
        if not split.get(part):
            raise RecordingError(f"{option}: give the {part} users too (the other users train)")
        unknown = [u for u in split[part] if u not in users]
        if unknown:
            raise RecordingError(f"{option}: unknown user {unknown[0]!r}; users imported: "
                                 f"{listed(u for u in users if u) or 'none (the names carry no user)'}")
    both = set(split["test"]) & set(split["val"])
    if both:
        raise RecordingError(f"user {sorted(both)[0]} is in both --test-users and --val-users")
    return {"test": list(split["test"]), "val": list(split["val"])}


def import_dataset(src: Path, out: Path, opts: ImportOptions) -> dict[str, Any]:
    """Import ``src`` into the dataset folder ``out``; returns the manifest written."""
    segments, manifest = prepare(src, opts)
    out.mkdir(parents=True, exist_ok=True)
    for seg in segments:
        write_segment(out, seg)
    manifest["source"]["sha256"] = source_hash(src)
    write_manifest(out, manifest)
    return manifest
