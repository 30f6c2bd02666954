"""Small imported datasets for the tests of several ``--data``: one CSV trial per user, at any rate."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tests.recordings.helpers import path_at, write_csv

from tipcast.kinematics.recordings.importer import ImportOptions, import_dataset
from tipcast.kinematics.recordings.mapping import Mapping


def make_dataset(root: Path, users: str = "BCDEFGHI", rate: float = 30.0, seconds: float = 12.0,
                 names: str = "{user}_{rep}", split: dict | None = None) -> Path:
    """``root/out``: one trial per user (``users`` one letter each, or "" for trials without users)."""
    src = root / "src"
    src.mkdir(parents=True)
    t = np.arange(int(seconds * rate)) / rate
    for k, user in enumerate(users or "abcde"):
        stem = f"{user}_{k + 1:03d}" if users else f"run{user}"
        write_csv(src / f"{stem}.csv", t, {"PSM1": path_at(t + k), "PSM2": path_at(t + k, 1)})
    out = root / "out"
    import_dataset(src, out, ImportOptions(mapping=Mapping(names=names if users else "{trial}")))
    if split is not None:  # a lab's own split, as a manifest may carry it
        doc = json.loads((out / "manifest.json").read_text())
        doc["split"] = split
        (out / "manifest.json").write_text(json.dumps(doc))
    return out
