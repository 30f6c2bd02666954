"""The tick grid: every trial scored on uniform ticks at one rate, split at pauses (PROTOCOL v3).

- Rate: the median sample interval of all arms pooled (``1 / median``, rounded to 6 significant digits, so
  stamps rounded to whole nanoseconds still give 30 Hz), unless a rate is given; a given rate resamples.
- Ticks: ``start + k / rate`` from the latest first sample of any arm to the earliest last one (arms on
  their own clocks share only that span; none at all is an error).
- Values: linear interpolation between the two samples around a tick, orientation by slerp
  (slerp of quaternions, ``_slerp``). A tick within 1e-6 of an interval of a sample takes that sample as
  it is, so a recording already on the grid (JIGSAWS) passes bit-identical.
- Pause: any arm without a sample for longer than ``pause_s`` (default ``max(0.1 s, 5 intervals)``: the
  operator off the pedal, a dropped connection). Ticks inside a pause are not made up; they split the
  trial into segments, and each segment becomes its own ``Trial``, so no estimate, shadow error or
  metric ever spans a pause. Segments shorter than ``MIN_TICKS`` are dropped (and counted).
- A PSM without a velocity gets the causal backward difference ``(p[k] - p[k-1]) * rate`` (0 at tick 0):
  damped velocity and the gate read velocity columns, and an estimate at tick t must not use t + 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from tipcast.kinematics.recordings.recording import (
    PSM_BLOCKS,
    Recording,
    RecordingError,
    Track,
    arm_blocks,
    clean,
)
from tipcast.kinematics.schema import N_COLUMNS
from tipcast.kinematics.schema import field as column_slice
from tipcast.kinematics.trial import Trial

PAUSE_MIN_S = 0.1
PAUSE_INTERVALS = 5
MIN_TICKS = 2
SNAP = 1e-6  # a tick this close to a sample (in intervals) takes the sample as it is
BLOCK = 1 << 18  # ticks slerped at a time


def pause_threshold(rate_hz: float, pause_s: float | None = None) -> float:
    return pause_s if pause_s is not None else max(PAUSE_MIN_S, PAUSE_INTERVALS / rate_hz)


def median_rate(tracks: list[Track]) -> float:
    """1 / the median interval between distinct sorted stamps of all ``tracks``, to 6 significant digits."""
    gaps = []
    for tr in tracks:
        d = np.diff(np.sort(tr.t))
        gaps.append(d[d > 0])
    return float(f"{1.0 / float(np.median(np.concatenate(gaps))):.6g}")


@dataclass
class Segment:
    """One pause-free stretch of a trial on the tick grid: ``columns[(block, field)]`` is (n, width)."""

    name: str
    trial: str
    index: int
    user: str
    task: str
    source: str
    rate_hz: float
    t: np.ndarray
    columns: dict[tuple[str, str], np.ndarray]
    skill: str = ""
    grs: float | None = None

    def to_trial(self) -> Trial:
        return segment_trial(self.name, self.user, self.task, self.rate_hz, len(self.t), self.columns,
                             self.source, self.skill, self.grs)


@dataclass
class GridReport:
    """What the grid did to one trial (the manifest and ``inspect`` print it)."""

    trial: str
    rate_hz: float
    pause_s: float
    interval_median_s: float
    interval_std_s: float
    pauses: list[tuple[float, float]] = field(default_factory=list)
    reordered: int = 0
    duplicates: int = 0
    dropped_segments: int = 0
    derived: list[str] = field(default_factory=list)
    arms: dict[str, str] = field(default_factory=dict)


def segment_trial(name: str, user: str, task: str, rate_hz: float, n: int,
                  columns: dict[tuple[str, str], np.ndarray], source: str = "", skill: str = "",
                  grs: float | None = None) -> Trial:
    """A 76-column ``Trial`` from grid columns; a missing PSM block copies the other one, other missing
    columns are 0."""
    frames = np.zeros((n, N_COLUMNS))
    for (block, name_), values in columns.items():
        frames[:, column_slice(block, name_)] = values
    present = {b for b, _ in columns}
    for block, other in (PSM_BLOCKS, PSM_BLOCKS[::-1]):
        if block not in present and other in present:
            for (b, name_), values in columns.items():
                if b == other:
                    frames[:, column_slice(block, name_)] = values
    return Trial(name=name, task=task, user=user, frames=frames, skill=skill, grs=grs, rate_hz=rate_hz,
                 source=source)


def _slerp(qa: np.ndarray, qb: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Unit quaternions (n, 4) a -> b at fractions w. By hand, as scipy's ``Slerp`` would precompute every
    interval of the recording (5x slower on an hour at 1 kHz); the same formula, checked against ``Slerp``
    in the tests."""
    qa = qa / np.linalg.norm(qa, axis=1, keepdims=True)
    qb = qb / np.linalg.norm(qb, axis=1, keepdims=True)
    dot = (qa * qb).sum(axis=1)
    qb = np.where((dot < 0)[:, None], -qb, qb)  # the shorter way round
    theta = np.arccos(np.clip(np.abs(dot), -1.0, 1.0))[:, None]
    w = w[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        sa, sb = np.sin((1 - w) * theta) / np.sin(theta), np.sin(w * theta) / np.sin(theta)
    small = theta[:, 0] < 1e-9  # (nearly) the same orientation: linear is exact to rounding
    sa[small], sb[small] = 1 - w[small], w[small]
    return sa * qa + sb * qb


def _quat(mats: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(mats.reshape(-1, 3, 3)).as_quat()


def _matrix(quats: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(quats).as_matrix().reshape(-1, 9)


def _interp(t: np.ndarray, values: np.ndarray, ticks: np.ndarray, dt: float, kind: str) -> np.ndarray:
    """``values`` at ``ticks``: exact samples as they are, else linear ("linear"), slerp of rotation
    matrices ("rotation") or of quaternions, returned as rotation matrices ("orientation")."""
    j = np.clip(np.searchsorted(t, ticks), 1, len(t) - 1)
    lo, hi = t[j - 1], t[j]
    near_lo, near_hi = np.abs(ticks - lo) <= SNAP * dt, np.abs(hi - ticks) <= SNAP * dt
    inexact = ~(near_lo | near_hi)
    if not inexact.any() and kind != "orientation":  # on the grid already (JIGSAWS): the samples as they are
        return values[np.where(near_hi, j, j - 1)]
    if kind != "linear":
        nearest = np.where(near_hi, j, j - 1)
        # quaternions: the (n, 4) samples at the ticks are gathered block by block, never whole (an hour
        # at 1 kHz: 115 MB an arm), beside the (n, 9) matrices that are the output
        out = values[nearest] if kind == "rotation" else np.empty((len(ticks), 9))
        for start in range(0, len(ticks), BLOCK):  # in blocks: slerp's temporaries stay ~100 MB
            sl = slice(start, start + BLOCK)
            idx = np.flatnonzero(inexact[sl]) + start
            a, b = values[j[idx] - 1], values[j[idx]]
            w = (ticks[idx] - lo[idx]) / (hi[idx] - lo[idx])
            if kind == "rotation":
                out[idx] = _matrix(_slerp(_quat(a), _quat(b), w))
            else:
                q = values[nearest[sl]]
                q[idx - start] = _slerp(a, b, w)
                out[sl] = _matrix(q)
        return out
    # in place, two arrays of the output's size at most (an hour at 1 kHz: 86 MB each)
    out = values[j - 1]
    step = values[j]
    step -= out
    step *= ((ticks - lo) / (hi - lo))[:, None]
    out += step
    del step
    out[near_lo] = values[(j - 1)[near_lo]]
    out[near_hi] = values[j[near_hi]]
    return out


def _overlap(tracks: dict[str, Track], where: str) -> tuple[float, float]:
    start = max(tr.t[0] for tr in tracks.values())
    end = min(tr.t[-1] for tr in tracks.values())
    if end <= start:
        spans = ", ".join(f"{a} {tr.t[0]:.6g}..{tr.t[-1]:.6g} s" for a, tr in tracks.items())
        raise RecordingError(f"{where}: arms without overlapping time ({spans})")
    return start, end


def _merged(spans: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[tuple[float, float]] = []
    for a, b in sorted(spans):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _kept_runs(kept: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], kept.astype(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _backward_velocity(pos: np.ndarray, rate_hz: float) -> np.ndarray:
    """``(p[k] - p[k-1]) * rate``, 0 at tick 0; in place in the output (no temporaries of its size), the
    same operations, so the same bits."""
    v = np.empty_like(pos)
    v[0] = 0.0
    np.subtract(pos[1:], pos[:-1], out=v[1:])
    v[1:] *= rate_hz
    return v


def grid(rec: Recording, rate_hz: float | None = None, pause_s: float | None = None, consume: bool = False
         ) -> tuple[list[Segment], GridReport]:
    """``rec``'s segments on the tick grid, and what was done (see the module docstring). ``consume``:
    empty ``rec.arms`` and free each arm's samples once it is on the grid (an hour of a two-arm bag at
    1 kHz: 230 MB an arm less at the peak)."""
    tracks = {arm: clean(tr, arm) for arm, tr in rec.arms.items()}
    if consume:
        rec.arms.clear()
    if not tracks:
        raise RecordingError(f"{rec.source}: no arm with a position in trial {rec.trial}")
    blocks = arm_blocks(list(tracks), rec.source)
    median = float(np.median(np.concatenate([np.diff(tr.t) for tr in tracks.values()])))
    rate = rate_hz if rate_hz is not None else median_rate(list(tracks.values()))
    dt = 1.0 / rate
    threshold = pause_threshold(rate, pause_s)
    report = GridReport(trial=rec.trial, rate_hz=rate, pause_s=threshold, interval_median_s=median,
                        interval_std_s=0.0, arms=blocks,
                        reordered=sum(tr.reordered for tr in tracks.values()),
                        duplicates=sum(tr.duplicates for tr in tracks.values()))
    start, end = _overlap(tracks, rec.source)
    n = int(np.floor((end - start) / dt + SNAP)) + 1
    ticks = start + dt * np.arange(n)
    kept = np.ones(n, bool)
    gaps_ok = []
    for tr in tracks.values():
        d = np.diff(tr.t)
        gaps_ok.append(d[d <= threshold])
        for i in np.flatnonzero(d > threshold):
            a, b = tr.t[i], tr.t[i + 1]
            report.pauses.append((float(a), float(b)))
            kept &= ~((ticks > a + SNAP * dt) & (ticks < b - SNAP * dt))
    report.pauses = _merged(report.pauses)  # the same pause seen by several arms counts once
    ok = np.concatenate(gaps_ok)
    report.interval_std_s = float(ok.std()) if len(ok) else 0.0
    columns: dict[tuple[str, str], np.ndarray] = {}
    for arm in list(tracks):
        tr = tracks.pop(arm)  # the last reference when consumed: freed after this arm
        for name in list(tr.fields):
            values = tr.fields.pop(name) if consume else tr.fields[name]
            kind = name if name in ("rotation", "orientation") else "linear"
            key = "rotation" if name == "orientation" else name
            columns[(blocks[arm], key)] = _interp(tr.t, values, ticks, dt, kind)
            del values
        del tr
    runs = [(a, b) for a, b in _kept_runs(kept) if b - a >= MIN_TICKS]
    report.dropped_segments = len(_kept_runs(kept)) - len(runs)
    segments = []
    for k, (a, b) in enumerate(runs):
        cols = {key: v[a:b] for key, v in columns.items()}
        for block in set(blocks.values()) & set(PSM_BLOCKS):
            if (block, "linear_velocity") not in cols:
                cols[(block, "linear_velocity")] = _backward_velocity(cols[(block, "position")], rate)
                if k == 0:
                    report.derived.append(f"{block}.linear_velocity")
        name = rec.trial if len(runs) == 1 else f"{rec.trial}.s{k + 1}"
        segments.append(Segment(name=name, trial=rec.trial, index=k, user=rec.user, task=rec.task,
                                source=rec.source, rate_hz=rate, t=ticks[a:b], columns=cols,
                                skill=rec.skill, grs=rec.grs))
    if not segments:
        raise RecordingError(f"{rec.source}: trial {rec.trial} has no stretch of {MIN_TICKS} ticks between "
                             f"pauses (pause threshold {threshold:g} s)")
    return segments, report
