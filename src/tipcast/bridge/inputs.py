"""What ``tipcast surgeon`` sends: the trials of a recording, whatever its form, and the one chosen.

``--data`` may be a JIGSAWS root (holding ``<task>/``), an imported dataset (``tipcast import``'s folder
with ``manifest.json``), a ROS bag (``run.mcap``, a ``.db3``, a ROS 1 ``.bag`` or a bag folder with
``metadata.yaml``: read by the recordings' bag reader and put on the tick grid at its own median rate) or
any other recording ``tipcast import`` reads (a CSV/TSV/Parquet table, a folder of them). Each trial keeps
its rate (``Trial.rate_hz``): the surgeon sends at that rate, and the patient's ``--frame-rate`` must match.
"""

from __future__ import annotations

from pathlib import Path

from tipcast.kinematics import KinematicsError, Trial, load_or_synthesize, split_by_user
from tipcast.kinematics.recordings import ImportOptions, is_dataset
from tipcast.kinematics.recordings.bag import is_bag
from tipcast.kinematics.recordings.importer import _is_jigsaws, prepare

#: how many trial names an error lists before "and N more"
SHOWN = 20


def load_recording(data: Path | None, task: str) -> list[Trial]:
    """The trials of ``data`` (see the module docstring; synthetic without it). Bad input: a
    ``KinematicsError`` (a ``ValueError``) naming the file."""
    if data is None or is_dataset(data) or _is_jigsaws(data) or (data / task).is_dir():
        return load_or_synthesize(data, task)
    if not data.exists():
        raise KinematicsError(f"{data}: no such file or folder")
    if is_bag(data) or data.is_file() or data.is_dir():
        # one pass of the importer, nothing written: the recording on the grid at its own rate
        segments, _ = prepare(data, ImportOptions())
        return [s.to_trial() for s in segments]
    raise KinematicsError(f"{data}: not a JIGSAWS folder, a dataset, a bag or a recording")


def choose_trial(trials: list[Trial], name: str | None) -> Trial:
    """The named trial or, without a name, the first test-user trial (fitting never saw it) when the
    protocol's split applies, else the first trial. An unknown name: a ``ValueError`` listing the choices."""
    if not trials:
        raise KinematicsError("the recording holds no trial")
    if name is None:
        try:
            test = split_by_user(trials).test
        except KinematicsError:  # e.g. one user only: no split, the first trial then
            test = []
        return test[0] if test else trials[0]
    by_name = {t.name: t for t in trials}
    if name not in by_name:
        names = sorted(by_name)
        more = f" and {len(names) - SHOWN} more" if len(names) > SHOWN else ""
        raise ValueError(f"unknown trial {name!r}; choose one of {', '.join(names[:SHOWN])}{more}")
    return by_name[name]


__all__ = ["choose_trial", "load_recording"]
