"""One entry point for "the data": a JIGSAWS folder when given, else the built-in synthetic set."""

from __future__ import annotations

from pathlib import Path

from tipcast.kinematics.loader import KinematicsError, load_task
from tipcast.kinematics.synthetic import synthetic_task
from tipcast.kinematics.trial import Trial


def load_or_synthesize(root: Path | str | None, task: str = "Knot_Tying", min_length: int = 1,
                       seed: int = 0) -> list[Trial]:
    """``load_task(root, task, min_length)``, or ``synthetic_task(seed)`` when ``root`` is None
    (then ``task`` is ignored: synthetic trials have task "Synthetic")."""
    if root is None:
        trials = synthetic_task(seed=seed)
        short = [t.name for t in trials if len(t) < min_length]
        if short:
            raise KinematicsError(f"synthetic trials {short} are shorter than min_length {min_length}")
        return trials
    return load_task(root, task, min_length=min_length)
