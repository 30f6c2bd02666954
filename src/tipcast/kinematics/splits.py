"""Splits by user, as the protocol defines them: no surgeon is ever in two splits."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

from tipcast.kinematics.loader import KinematicsError
from tipcast.kinematics.trial import Trial

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class UserSplit:
    """Which users go to train / validation / test."""

    train: tuple[str, ...]
    val: tuple[str, ...]
    test: tuple[str, ...]

    def __post_init__(self) -> None:
        seen: dict[str, str] = {}
        for part in ("train", "val", "test"):
            for user in getattr(self, part):
                if user in seen:
                    raise ValueError(f"user {user} is in both {seen[user]} and {part}")
                seen[user] = part


#: PROTOCOL.md: train B, D, F, G, H; validation C; test E, I.
PROTOCOL_SPLIT = UserSplit(train=("B", "D", "F", "G", "H"), val=("C",), test=("E", "I"))


@dataclass(frozen=True)
class Split:
    """Trials per split, plus the user assignment that produced them."""

    train: list[Trial]
    val: list[Trial]
    test: list[Trial]
    users: UserSplit


def positional_split(users: Sequence[str]) -> UserSplit:
    """The protocol's split by position for users with other names (an imported recording): sorted, the
    2nd is validation, the 4th and the last are test (B..I: C; E, I, exactly PROTOCOL_SPLIT), the rest
    train. Fewer than 5 users: the 2nd validates, the last tests."""
    users = sorted(users)
    if len(users) < 3:
        raise KinematicsError(f"a split by user needs at least 3 users, got {users}")
    test = (users[3], users[-1]) if len(users) >= 5 else (users[-1],)
    val = (users[1],)
    return UserSplit(train=tuple(u for u in users if u not in test + val), val=val, test=test)


def split_by_user(trials: Sequence[Trial], split: UserSplit = PROTOCOL_SPLIT) -> Split:
    """Partition ``trials`` by user. Trials of users named in no split are left out (e.g. an extra user
    in another task); any split that ends up empty raises KinematicsError naming it. With the default
    split and none of its users present (a recording whose users have other names), the split is
    ``positional_split`` of the users present, with a logged warning naming it."""
    present = sorted({t.user for t in trials})
    if split is PROTOCOL_SPLIT and present and not set(present) & {*split.train, *split.val, *split.test}:
        split = positional_split(present)
        log.warning("users %s are not JIGSAWS': split by position, train %s, validation %s, test %s",
                    ",".join(present), ",".join(split.train), ",".join(split.val), ",".join(split.test))
    parts: dict[str, list[Trial]] = {"train": [], "val": [], "test": []}
    owner = {u: part for part in parts for u in getattr(split, part)}
    for trial in trials:
        part = owner.get(trial.user)
        if part is not None:
            parts[part].append(trial)
    for part, members in parts.items():
        if not members:
            raise KinematicsError(f"split {part!r} is empty: no trial of users {getattr(split, part)} "
                                  f"among the {len(trials)} trials (users present: {present})")
    return Split(train=parts["train"], val=parts["val"], test=parts["test"], users=split)


def louo_folds(trials: Sequence[Trial]) -> list[Split]:
    """Leave-one-user-out folds, one per user (8 on JIGSAWS), in user order.

    Fold k tests user k; its validation user is the next user in alphabetical order, wrapping around
    (so every user is validation exactly once and never in the same fold as its test role); the
    remaining users train.
    """
    users = sorted({t.user for t in trials})
    if len(users) < 3:
        raise KinematicsError(f"leave-one-user-out needs at least 3 users, got {users}")
    folds = []
    for k, test_user in enumerate(users):
        val_user = users[(k + 1) % len(users)]
        train = tuple(u for u in users if u not in (test_user, val_user))
        folds.append(split_by_user(trials, UserSplit(train=train, val=(val_user,), test=(test_user,))))
    return folds
