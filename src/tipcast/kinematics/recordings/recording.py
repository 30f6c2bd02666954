"""The recording model: trials of named arms, each arm on its own clock, in SI units.

A ``Recording`` is what every reader produces (delimited text, Parquet, ROS bags, the JIGSAWS layout):
one trial, with its user, task and source, and per arm a ``Track``: sample times ``t`` in seconds
(float64) and fields in SI units (``position`` in metres, ``linear_velocity`` in m/s, ``rotation`` as
9 row-major matrix entries or ``orientation`` as a quaternion x y z w, ``angular_velocity`` in rad/s,
``gripper`` in rad). Only ``position`` is required. ``clean`` sorts out-of-order samples, drops duplicate
stamps (both counted) and refuses what no reordering can explain; ``tipcast.kinematics.recordings.grid``
then puts the arms on one uniform tick grid.

Arms are named as the source names them (``PSM1``, ``MTML``, ``left``); ``BLOCKS`` says which of the
76-column JIGSAWS blocks each name fills when a recording becomes ``Trial`` frames (``arm_blocks``).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from tipcast.kinematics.loader import KinematicsError
from tipcast.kinematics.schema import FIELDS, PHYSICAL_BOUNDS

#: width of each field (the JIGSAWS block layout)
WIDTH = {name: stop - start for name, (start, stop) in FIELDS.items()}
#: a sample may arrive this late (seconds behind the latest stamp so far) and still be sorted in;
#: anything later is a clock that jumped back (two files concatenated, a clock reset): an error
MAX_REORDER_S = 0.5
#: |value| bounds of each field (``schema.PHYSICAL_BOUNDS``; a quaternion's entries lie in [-1, 1])
BOUNDS = {**PHYSICAL_BOUNDS, "orientation": (1.5, "")}
#: source units -> SI factor
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9}
LENGTH_UNITS = {"m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6}

#: arm names (case-insensitive) -> JIGSAWS block; dVRK names first, then tipcast's own. dVRK's teleoperation
#: pairs MTMR with PSM1 and MTML with PSM2 (its console configurations), so PSM1 is the right hand's arm; the
#: robot bridge's topics (``bridge.poses``) read this same table.
BLOCKS = {
    "psm2": "psm_left", "psm_left": "psm_left", "left": "psm_left",
    "psm1": "psm_right", "psm_right": "psm_right", "right": "psm_right",
    "mtml": "master_left", "master_left": "master_left",
    "mtmr": "master_right", "master_right": "master_right",
}
PSM_BLOCKS = ("psm_left", "psm_right")


class RecordingError(KinematicsError):
    """A bad recording; the message names the file (row, column or topic) and what is wrong."""


def listed(names: Iterable[object]) -> str:
    """``names`` comma-separated for a one-line message: a name with a line break or other unprintable
    character (a hand-edited manifest's) is shown quoted, escaped."""
    return ", ".join(n if n.isprintable() else repr(n) for n in map(str, names))


def unit_factor(unit: str, kind: str, where: str) -> float:
    """SI factor of a time (``kind="time"``) or length unit; an unknown unit is a RecordingError."""
    table = TIME_UNITS if kind == "time" else LENGTH_UNITS
    if unit not in table:
        raise RecordingError(f"{where}: unknown {kind} unit {unit!r}; expected one of "
                             f"{', '.join(k for k in table if k.isascii())}")
    return table[unit]


@dataclass
class Track:
    """One arm's samples on its own clock: ``t`` (n,) seconds, ``fields`` name -> (n, width) SI values.

    ``rows``: the source's row (line, message) number of each sample, for error messages."""

    t: np.ndarray
    fields: dict[str, np.ndarray]
    source: str
    rows: np.ndarray | None = None
    row_word: str = "row"
    reordered: int = 0
    duplicates: int = 0

    def where(self, i: int) -> str:
        row = int(self.rows[i]) if self.rows is not None else i + 1
        return f"{self.source}, {self.row_word} {row}"


@dataclass
class Recording:
    """One trial: its arms' tracks plus who, what and where from."""

    trial: str
    user: str
    task: str
    source: str
    arms: dict[str, Track]
    skill: str = ""
    grs: float | None = None
    notes: list[str] = field(default_factory=list)


def _check_finite(track: Track, arm: str) -> None:
    bad = ~np.isfinite(track.t)
    if bad.any():
        i = int(np.argmax(bad))
        raise RecordingError(f"{track.where(i)}: time is not a number ({track.t[i]!r}) for arm {arm}")
    for name, values in track.fields.items():
        bad = ~np.isfinite(values).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise RecordingError(f"{track.where(i)}: {arm} {name} is not a number ({values[i].tolist()})")
        if name == "orientation" and (np.linalg.norm(values, axis=1) < 0.5).any():
            i = int(np.argmax(np.linalg.norm(values, axis=1) < 0.5))
            raise RecordingError(f"{track.where(i)}: {arm} orientation {values[i].tolist()} is not a unit "
                                 "quaternion (x y z w)")
        bound, unit = BOUNDS[name]
        beyond = (np.abs(values) > bound).any(axis=1)
        if beyond.any():
            i = int(np.argmax(beyond))
            raise RecordingError(f"{track.where(i)}: {arm} {name} {values[i].tolist()} is beyond the "
                                 f"physical bound {bound:g} {unit} (after the unit conversion; wrong unit?)")


def clean(track: Track, arm: str) -> Track:
    """``track`` checked (finite, within physical bounds, >= 2 samples), sorted by time with duplicate
    stamps dropped (the first kept); ``reordered`` and ``duplicates`` count what was done."""
    n = len(track.t)
    if n == 0:
        raise RecordingError(f"{track.source}: no samples for arm {arm} (empty)")
    if n == 1:
        raise RecordingError(f"{track.where(0)}: only one sample for arm {arm}; need at least two")
    _check_finite(track, arm)
    t = track.t
    late = np.maximum.accumulate(t) - t  # how far each sample lies behind the latest stamp before it
    if (late > MAX_REORDER_S).any():
        i = int(np.argmax(late > MAX_REORDER_S))
        raise RecordingError(f"{track.where(i)}: time goes backwards by {late[i]:.6g} s for arm {arm} "
                             f"(more than the {MAX_REORDER_S:g} s a reordered sample may be late)")
    reordered = int((np.diff(t) < 0).sum())
    order = np.argsort(t, kind="stable") if reordered else np.arange(n)
    t = t[order]
    keep = np.ones(n, bool)
    keep[1:] = np.diff(t) > 0
    duplicates = int(n - keep.sum())
    if keep.sum() < 2:
        raise RecordingError(f"{track.where(0)}: only one distinct time stamp for arm {arm}; need two")
    if not reordered and not duplicates:  # the usual case: no copy (an hour at 1 kHz is 86 MB a field)
        return Track(t=t, fields=track.fields, source=track.source, rows=track.rows, row_word=track.row_word)
    idx = order[keep]
    rows = None if track.rows is None else track.rows[idx]
    return Track(t=t[keep], fields={k: v[idx] for k, v in track.fields.items()}, source=track.source,
                 rows=rows, row_word=track.row_word, reordered=reordered, duplicates=duplicates)


def arm_blocks(arms: list[str], where: str) -> dict[str, str]:
    """Which JIGSAWS block each arm fills: known names by ``BLOCKS``; the other arms, in sorted order, take
    the PSM blocks still free. A one-PSM recording fills the first PSM block; ``trial_frames`` copies it
    into the second (pooled metrics over both blocks are then exactly the one arm's)."""
    blocks: dict[str, str] = {}
    for arm in arms:
        block = BLOCKS.get(arm.lower())
        if block is not None and block in blocks.values():
            raise RecordingError(f"{where}: arms {[a for a in blocks if blocks[a] == block] + [arm]} "
                                 f"both map to {block}")
        if block is not None:
            blocks[arm] = block
    free = [b for b in PSM_BLOCKS if b not in blocks.values()]
    others = sorted(a for a in arms if a not in blocks)
    if len(others) > len(free):
        raise RecordingError(f"{where}: {len(others)} arms {others} without a known name but only "
                             f"{len(free)} PSM block(s) free; name them PSM1/PSM2 (MTML/MTMR for masters)")
    blocks.update(zip(others, free, strict=False))
    if not any(b in PSM_BLOCKS for b in blocks.values()):
        raise RecordingError(f"{where}: no patient-side arm among {arms} (only masters)")
    return blocks
