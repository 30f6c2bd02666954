"""One entry point for "the data": an imported dataset (a folder with ``manifest.json``, written by
``tipcast import``), a JIGSAWS folder, or the built-in synthetic set when no path is given."""

from __future__ import annotations

from pathlib import Path

from tipcast.kinematics.loader import KinematicsError, load_task
from tipcast.kinematics.recordings.dataset import is_dataset, read_dataset
from tipcast.kinematics.synthetic import synthetic_task
from tipcast.kinematics.trial import Trial


def load_or_synthesize(root: Path | str | None, task: str = "Knot_Tying", min_length: int = 1,
                       seed: int = 0) -> list[Trial]:
    """``read_dataset(root, task)`` for an imported dataset, else ``load_task(root, task, min_length)``, or
    ``synthetic_task(seed)`` when ``root`` is None (then ``task`` is ignored: synthetic trials have task
    "Synthetic"). A dataset of one task serves any ``task``."""
    if root is None:
        trials = synthetic_task(seed=seed)
        short = [t.name for t in trials if len(t) < min_length]
        if short:
            raise KinematicsError(f"synthetic trials {short} are shorter than min_length {min_length}")
        return trials
    if is_dataset(root):
        return read_dataset(root, task, min_length=min_length)
    return load_task(root, task, min_length=min_length)
