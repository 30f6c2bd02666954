"""Several trials in one recording (a dVRK session bag holds a whole afternoon): ``--trials-by``.

- ``gap:S`` (e.g. ``gap:5``): a stretch of more than S seconds without any arm's sample ends a trial.
  Shorter gaps stay pauses inside the trial (the grid splits those into segments, ``.s<k>``).
- ``topic:NAME`` (a bag's ``/console/operator_present``, say): each stretch where that topic says true
  (``std_msgs/Bool`` data, ``sensor_msgs/Joy`` first button, the dVRK console's form) is a trial, from its
  rising to its falling edge (the last one open to the end of the recording). Operator-present events
  carry log times in dVRK bags; a Joy's header stamp is used when set.

Trial k (from 1) of a recording ``T`` is named ``T.t<k>`` with T's user and task; a stretch where some arm
has fewer than 2 samples is dropped (noted). One stretch only: the recording keeps its name.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from tipcast.kinematics.recordings.bag import is_bag
from tipcast.kinematics.recordings.recording import Recording, RecordingError, Track

FLAG_TYPES = ("std_msgs/msg/Bool", "sensor_msgs/msg/Joy")


def parse_trials_by(spec: str | None, where: str = "--trials-by") -> tuple[str, float | str] | None:
    """``"gap:5"`` -> ("gap", 5.0), ``"topic:/console/operator_present"`` -> ("topic", that); None: None."""
    if spec is None:
        return None
    kind, sep, arg = spec.partition(":")
    if kind == "gap" and sep:
        try:
            gap = float(arg)
        except ValueError:
            gap = float("nan")
        if not gap > 0 or not np.isfinite(gap):
            raise RecordingError(f"{where}: gap:S needs S > 0 seconds, got {arg!r}")
        return "gap", gap
    if kind == "topic" and arg.strip():
        return "topic", arg.strip()
    raise RecordingError(f"{where}: expected gap:SECONDS or topic:NAME (e.g. "
                         f"topic:/console/operator_present), got {spec!r}")


def gap_ranges(tracks: dict[str, Track], gap_s: float) -> list[tuple[float, float]]:
    """Stretches between gaps of more than ``gap_s`` in the union of all arms' stamps."""
    t = np.sort(np.concatenate([tr.t for tr in tracks.values()]))
    cuts = np.flatnonzero(np.diff(t) > gap_s)
    starts = np.concatenate([[t[0]], t[cuts + 1]])
    ends = np.concatenate([t[cuts], [t[-1]]])
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def flag_ranges(t: np.ndarray, on: np.ndarray) -> list[tuple[float, float]]:
    """Stretches where the flag (events at times ``t``) is on: rising edge to falling edge."""
    order = np.argsort(t, kind="stable")
    t, on = t[order], on[order].astype(bool)
    ranges, start = [], None
    for ti, v in zip(t.tolist(), on.tolist(), strict=True):
        if v and start is None:
            start = ti
        elif not v and start is not None:
            ranges.append((start, ti))
            start = None
    if start is not None:
        ranges.append((start, float("inf")))
    return ranges


def read_flag(path: Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """(times s, on) of a Bool or Joy topic of a bag; a missing topic or another type is one line."""
    from rosbags.highlevel import AnyReader  # as bag.read_bag: only bag users pay for it
    from rosbags.typesys import Stores, get_typestore

    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                found = ", ".join(sorted({c.topic for c in reader.connections}))
                raise RecordingError(f"{path}: no topic {topic} for --trials-by (topics: {found})")
            if conns[0].msgtype not in FLAG_TYPES:
                raise RecordingError(f"{path}, topic {topic}: {conns[0].msgtype}, expected one of "
                                     f"{', '.join(FLAG_TYPES)}")
            times, on = [], []
            for conn, log_ns, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                if conn.msgtype == FLAG_TYPES[0]:
                    times.append(log_ns * 1e-9)
                    on.append(bool(msg.data))
                else:
                    stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                    times.append(stamp if stamp > 0 else log_ns * 1e-9)
                    on.append(len(msg.buttons) > 0 and msg.buttons[0] != 0)
    except RecordingError:
        raise
    except Exception as e:  # rosbags' own errors for a corrupt bag or message
        raise RecordingError(f"{path}, topic {topic}: cannot be read ({type(e).__name__}: {e})") from None
    if not times:
        raise RecordingError(f"{path}, topic {topic}: no messages, so no trials")
    return np.array(times), np.array(on)


def _slice(tr: Track, a: float, b: float) -> Track:
    sel = (tr.t >= a) & (tr.t <= b)
    return replace(tr, t=tr.t[sel], fields={k: v[sel] for k, v in tr.fields.items()},
                   rows=None if tr.rows is None else tr.rows[sel])


def split_recording(rec: Recording, ranges: list[tuple[float, float]]) -> list[Recording]:
    """``rec`` cut into one recording per time range (module docstring)."""
    out, dropped = [], 0
    for a, b in ranges:
        arms = {arm: _slice(tr, a, b) for arm, tr in rec.arms.items()}
        if any(len(tr.t) < 2 for tr in arms.values()):
            dropped += 1
            continue
        out.append(replace(rec, arms=arms, notes=list(rec.notes)))
    if not out:
        raise RecordingError(f"{rec.source}: no trial with two samples of every arm in the --trials-by "
                             f"stretches ({len(ranges)} found)")
    if len(out) > 1:
        out = [replace(r, trial=f"{rec.trial}.t{k + 1}") for k, r in enumerate(out)]
    if dropped:
        out[0].notes.append(f"--trials-by: {dropped} stretch(es) without two samples of every arm dropped")
    return out


def trials_of(rec: Recording, spec: tuple[str, float | str] | None, path: Path) -> list[Recording]:
    """The trials of one recording under ``--trials-by`` (itself without it)."""
    if spec is None:
        return [rec]
    kind, arg = spec
    if kind == "gap":
        ranges = gap_ranges(rec.arms, float(arg))
    else:
        if not is_bag(path):
            raise RecordingError(f"{path}: --trials-by topic:{arg} needs a ROS bag (use gap:S for tables)")
        ranges = flag_ranges(*read_flag(path, str(arg)))
    return split_recording(rec, ranges)
