"""Several data folders at once (``--data`` given more than once), at one rate, split by user.

- Sources: each ``--data`` is a JIGSAWS root (read for every ``--task``), an imported dataset (its trials of
  those tasks; a one-task dataset serves any task) or, with no ``--data`` at all, the built-in synthetic set.
- Users: a user id found in two sources names two people (lab A's ``B`` is not JIGSAWS' ``B``), so where
  ids clash each clashing source's users and trial names become ``<source>:<id>`` (the source is its folder
  name, numbered when two folders share one; all of that source's users, so that they read alike). Two
  tasks of one JIGSAWS root share their users (the same surgeons), so they never clash.
- Rate: all trials must share one. Sources at different rates are refused in one line naming each rate,
  unless a rate is given (``--rate HZ``): then every trial is resampled to it (``recordings.resample``).
- Split: ``--test-users`` / ``--val-users`` name them over all sources (the rest train). Without them each
  source is split on its own and the parts pooled: its manifest's ``split`` when it has one, else the
  protocol's (JIGSAWS' users; by position when some part of it would be empty), or, in a recording
  without users (every user empty or ``unknown``), by trial (with a warning). So one JIGSAWS root gives
  exactly today's split.
"""

from __future__ import annotations

import hashlib
import logging
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from tipcast.kinematics.loader import KinematicsError, load_task
from tipcast.kinematics.recordings.dataset import UNITS, is_dataset, manifest_split, read_dataset
from tipcast.kinematics.recordings.recording import listed
from tipcast.kinematics.recordings.resample import resample_trial
from tipcast.kinematics.splits import PROTOCOL_SPLIT, Split, UserSplit, positional_split, split_by_user
from tipcast.kinematics.synthetic import synthetic_task
from tipcast.kinematics.trial import Trial

log = logging.getLogger(__name__)
NO_USER = ("", "unknown")
#: two rates closer than this (relative) are one rate (a median of rounded stamps: 29.99999 Hz is 30 Hz)
RATE_TOLERANCE = 1e-6
_SEGMENT = re.compile(r"\.s\d+$")


@dataclass
class Source:
    """One ``--data``: its label, trials (users as read), manifest split, and a fingerprint of its data."""

    root: Path | None
    label: str
    trials: list[Trial]
    split: dict[str, list[str]] | None = None
    clash_users: set[str] = field(default_factory=set)
    clash_names: set[str] = field(default_factory=set)

    def user(self, user: str) -> str:
        return f"{self.label}:{user}" if user in self.clash_users else user

    def named(self, trials: Sequence[Trial]) -> list[Trial]:
        """``trials`` with this source's clashing users and trial names prefixed by its label."""
        if not self.clash_users and not self.clash_names:
            return list(trials)
        return [replace(t, user=self.user(t.user), name=f"{self.label}:{t.name}" if t.name in self.clash_names
                        or t.user in self.clash_users else t.name) for t in trials]

    @property
    def rate_hz(self) -> float:
        return self.trials[0].rate_hz

    def describe(self) -> dict[str, Any]:
        """What a checkpoint records of it: name, path, rate, units, tasks, trials and a SHA-256 of the
        frames as used (after any resampling)."""
        h = hashlib.sha256()
        for t in self.trials:
            h.update(f"{t.name}/{t.user}/{t.frames.shape}".encode())
            h.update(t.frames.tobytes())
        return {"name": self.label, "path": None if self.root is None else str(self.root),
                "rate_hz": self.rate_hz, "units": dict(UNITS), "tasks": sorted({t.task for t in self.trials}),
                "trials": len(self.trials), "sha256": h.hexdigest()}


def _read_one(root: Path, tasks: Sequence[str], min_length: int) -> tuple[list[Trial], dict | None]:
    if not is_dataset(root):
        return [t for task in tasks for t in load_task(root, task, min_length=min_length)], None
    trials = read_dataset(root, None, min_length=min_length)
    present = {t.task for t in trials}
    wanted = [t for t in trials if t.task in tasks]
    if not wanted:
        if len(present) > 1:  # as read_dataset: a dataset of one task serves any --task
            raise KinematicsError(f"{root}: no trials of task(s) {listed(tasks)} in this dataset "
                                  f"(tasks: {listed(sorted(present))})")
        wanted = trials
    return wanted, manifest_split(root)


def _labels(roots: Sequence[Path]) -> list[str]:
    names = [r.resolve().name or str(r) for r in roots]
    count = Counter(names)
    seen: Counter[str] = Counter()
    out = []
    for n in names:
        seen[n] += 1
        out.append(n if count[n] == 1 else f"{n}{seen[n]}")
    return out


def check_rates(sources: Sequence[Source], rate_hz: float | None) -> None:
    """Refuse sources at different rates unless ``rate_hz`` resamples them all (one line naming them)."""
    rates = {f"{s.label} {t.rate_hz:g} Hz" for s in sources for t in s.trials}
    values = sorted({t.rate_hz for s in sources for t in s.trials})
    if rate_hz is None and values[-1] - values[0] > RATE_TOLERANCE * values[-1]:
        raise KinematicsError(f"the data have different rates ({listed(sorted(rates))}): give --rate HZ "
                              f"to resample all of it to one rate (or import each at one --rate)")


def load_sources(roots: Sequence[Path | str], tasks: Sequence[str] = ("Knot_Tying",),
                 rate_hz: float | None = None, min_length: int = 1, seed: int = 0) -> list[Source]:
    """The sources of ``roots`` (none: the synthetic set) at one rate, users distinct across sources."""
    if not tasks or len(set(tasks)) != len(tasks):
        raise KinematicsError(f"--task {listed(tasks)}: give each task once")
    if not roots:
        sources = [Source(None, "synthetic", synthetic_task(seed=seed))]
    else:
        paths = [Path(r) for r in roots]
        twice = [str(p) for p, n in Counter(p.resolve() for p in paths).items() if n > 1]
        if twice:
            raise KinematicsError(f"--data {twice[0]} is given twice")
        sources = []
        for path, label in zip(paths, _labels(paths), strict=True):
            trials, split = _read_one(path, tasks, min_length)
            sources.append(Source(path, label, trials, split))
    check_rates(sources, rate_hz)
    if rate_hz is not None:
        for s in sources:
            s.trials = [resample_trial(t, rate_hz) for t in s.trials]
    return _distinct(sources)


def _distinct(sources: list[Source]) -> list[Source]:
    """Mark the users and trial names of each source that clash with another source's (module doc);
    ``Source.named`` applies the prefix. The split of a source is made on its own ids (``split_sources``)."""
    owners: dict[str, set[int]] = {}
    names: dict[str, set[int]] = {}
    for i, s in enumerate(sources):
        for t in s.trials:
            owners.setdefault(t.user, set()).add(i)
            names.setdefault(t.name, set()).add(i)
    for i, s in enumerate(sources):
        clash = sorted(u for u, o in owners.items() if len(o) > 1 and i in o and u not in NO_USER)
        # all of a clashing source's users, so that one dataset's users are named one way
        s.clash_users = {t.user for t in s.trials if t.user not in NO_USER} if clash else set()
        s.clash_names = {n for n, o in names.items() if len(o) > 1 and i in o}
        if clash:
            log.warning("users %s of %s are also in another --data: its users are named %s:<user>",
                        ",".join(clash), s.label, s.label)
    return sources


def pooled(sources: Sequence[Source]) -> list[Trial]:
    """Every source's trials, with the ids that clash prefixed."""
    return [t for s in sources for t in s.named(s.trials)]


def _by_trial(trials: Sequence[Trial], label: str) -> Split:
    """A recording without users: each trial (its pause segments together) stands for a user."""
    base = {t.name: _SEGMENT.sub("", t.name) for t in trials}
    if len(set(base.values())) < 3:
        raise KinematicsError(f"{label}: no users and fewer than 3 trials: nothing to split into train, "
                              f"validation and test")
    users = positional_split(sorted(set(base.values())))
    log.warning("%s: no users (every trial's user is empty or unknown): split by trial, train %s, "
                "validation %s, test %s", label, ",".join(users.train), ",".join(users.val),
                ",".join(users.test))
    renamed = [replace(t, user=base[t.name]) for t in trials]
    split = split_by_user(renamed, users)
    back = {t.name: t for t in trials}
    return Split(*([back[t.name] for t in part] for part in (split.train, split.val, split.test)),
                 users=users)


def _named_split(present: Sequence[str], test: Sequence[str], val: Sequence[str],
                 train: Sequence[str] | None, where: str) -> UserSplit:
    for option, users in (("--test-users", test), ("--val-users", val), ("train", train or ())):
        unknown = [u for u in users if u not in present]
        if unknown:
            raise KinematicsError(f"{where}{option}: unknown user {unknown[0]!r}; users present: "
                                  f"{listed(present) or 'none (the recording has no users)'}")
    try:
        rest = [u for u in present if u not in (*test, *val)]
        return UserSplit(train=tuple(train if train is not None else rest), val=tuple(val), test=tuple(test))
    except ValueError as e:  # a user in two parts (one line: the message may quote a hand-edited name)
        raise KinematicsError(f"{where}{' '.join(str(e).split())}") from None


def _source_split(s: Source) -> Split:
    present = sorted({t.user for t in s.trials})
    if s.split is not None:
        users = _named_split(present, s.split["test"], s.split["val"], s.split.get("train"),
                             f"{s.root} manifest split: ")
        return split_by_user(s.trials, users)
    if all(u in NO_USER for u in present):
        return _by_trial(s.trials, s.label)
    p = PROTOCOL_SPLIT
    if all(set(present) & set(part) for part in (p.train, p.val, p.test)):
        return split_by_user(s.trials, p)
    users = positional_split(present)  # other names, or JIGSAWS letters that leave a part empty
    log.warning("%s: users %s are not JIGSAWS': split by position, train %s, validation %s, test %s", s.label,
                ",".join(present), ",".join(users.train), ",".join(users.val), ",".join(users.test))
    return split_by_user(s.trials, users)


def split_sources(sources: Sequence[Source], test_users: Sequence[str] | None = None,
                  val_users: Sequence[str] | None = None) -> Split:
    """Train / validation / test over all sources (module docstring); no user is in two parts."""
    if (test_users is None) != (val_users is None):
        raise KinematicsError("--test-users and --val-users go together (the other users train)")
    if test_users is not None and val_users is not None:
        trials = pooled(sources)
        users = _named_split(sorted({t.user for t in trials}), test_users, val_users, None, "")
        return split_by_user(trials, users)
    parts = []
    for s in sources:
        p = _source_split(s)
        parts.append(Split(s.named(p.train), s.named(p.val), s.named(p.test), users=UserSplit(
            *(tuple(s.user(u) for u in getattr(p.users, k)) for k in ("train", "val", "test")))))
    if len(parts) == 1:
        return parts[0]
    keys = ("train", "val", "test")
    users = UserSplit(*(tuple(u for p in parts for u in getattr(p.users, k)) for k in keys))
    return Split(*([t for p in parts for t in getattr(p, k)] for k in keys), users=users)
