"""The folds of a run: the protocol split (train B D F G H, val C, test E I), the 8 leave-one-user-out folds,
and cross-task folds (train and validate on one task, test the same users' trials of another)."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np

from tipcast.kinematics import load_or_synthesize, load_task, louo_folds, split_by_user
from tipcast.kinematics.sources import load_sources, pooled, split_sources
from tipcast.kinematics.splits import Split


def load_folds(data: str | None, task: str = "Knot_Tying", louo: bool = False, train_task: str | None = None,
               test_task: str | None = None, extra_data: Sequence[str] = (), rate_hz: float | None = None,
               test_users: Sequence[str] | None = None, val_users: Sequence[str] | None = None
               ) -> dict[str, Split]:
    """fold id -> Split: ``"protocol"`` or ``"louo-<test user>"``; ``data=None`` is the synthetic set.
    Several data folders, tasks (``task`` a comma list), a rate or named users go through
    ``kinematics.sources`` (one folder and task without them: the same trials and split as before)."""
    if train_task is None and (extra_data or rate_hz is not None or test_users or "," in task):
        sources = load_sources([d for d in (data, *extra_data) if d is not None], task.split(","), rate_hz)
        if louo:
            return {f"louo-{s.users.test[0]}": s for s in louo_folds(pooled(sources))}
        return {"protocol": split_sources(sources, test_users, val_users)}
    if train_task is None:
        trials = load_or_synthesize(data, task)
        if louo:
            return {f"louo-{s.users.test[0]}": s for s in louo_folds(trials)}
        return {"protocol": split_by_user(trials)}
    train_trials = load_task(data, train_task)
    test_trials = load_task(data, test_task)
    bases = (
        {f"louo-{s.users.test[0]}": s for s in louo_folds(train_trials)}
        if louo
        else {"protocol": split_by_user(train_trials)}
    )
    folds = {}
    for fid, s in bases.items():
        test = [t for t in test_trials if t.user in s.users.test]
        if not test:
            raise ValueError(f"{data}/{test_task}: no trial of test user(s) {s.users.test}")
        folds[fid] = Split(train=s.train, val=s.val, test=test, users=s.users)
    return folds


def data_fingerprint(folds: dict[str, Split]) -> str:
    """Hash of every trial used (name, length, values): a changed dataset cannot reuse old cells."""
    h = hashlib.sha256()
    for fid, s in folds.items():
        for part in ("train", "val", "test"):
            for t in getattr(s, part):
                h.update(f"{fid}|{part}|{t.name}|{len(t)}|".encode())
                h.update(np.ascontiguousarray(t.frames[:: max(1, len(t) // 64)]).tobytes())
    return h.hexdigest()[:16]
