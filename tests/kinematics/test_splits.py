"""User splits: the protocol's split and leave-one-user-out folds never put one user in two places."""

from __future__ import annotations

import pytest

from tipcast.kinematics import PROTOCOL_SPLIT, KinematicsError, Split, UserSplit, louo_folds, split_by_user
from tipcast.kinematics.synthetic import synthetic_task


def users(split: Split) -> tuple[set[str], set[str], set[str]]:
    return ({t.user for t in split.train}, {t.user for t in split.val}, {t.user for t in split.test})


@pytest.fixture(scope="module")
def trials():
    return synthetic_task(seed=0, trials_per_user=2, config=None)


def test_protocol_split(trials) -> None:
    split = split_by_user(trials)
    assert users(split) == ({"B", "D", "F", "G", "H"}, {"C"}, {"E", "I"})
    assert len(split.train) + len(split.val) + len(split.test) == len(trials)
    assert split.users == PROTOCOL_SPLIT


def test_overlapping_user_split_rejected() -> None:
    with pytest.raises(ValueError, match="user C is in both train and test"):
        UserSplit(train=("B", "C"), val=("D",), test=("C",))


def test_empty_split_named(trials) -> None:
    without_c = [t for t in trials if t.user != "C"]
    with pytest.raises(KinematicsError, match=r"split 'val' is empty"):
        split_by_user(without_c)


def test_louo_folds(trials) -> None:
    folds = louo_folds(trials)
    assert len(folds) == 8
    assert [next(iter(users(f)[2])) for f in folds] == list("BCDEFGHI")
    assert sorted(next(iter(users(f)[1])) for f in folds) == list("BCDEFGHI")  # each user validates once
    for fold in folds:
        train, val, test = users(fold)
        assert not (train & val or train & test or val & test)
        assert len(train) == 6 and len(val) == len(test) == 1
        assert len(fold.train) + len(fold.val) + len(fold.test) == len(trials)
    # documented choice: the validation user is the next user in order, wrapping around
    assert users(folds[0])[1] == {"C"} and users(folds[-1])[1] == {"B"}


def test_louo_needs_three_users(trials) -> None:
    with pytest.raises(KinematicsError, match="at least 3 users"):
        louo_folds([t for t in trials if t.user in "BC"])


def test_users_with_other_names_are_split_by_position() -> None:
    from dataclasses import replace

    from tipcast.kinematics import synthetic_task
    from tipcast.kinematics.splits import positional_split

    assert positional_split(list("BCDEFGHI")) == PROTOCOL_SPLIT  # the protocol's positions
    trials = [replace(t, user=f"S{ord(t.user) - 65}") for t in synthetic_task(trials_per_user=1)]
    split = split_by_user(trials)
    assert split.users == UserSplit(train=("S1", "S3", "S5", "S6", "S7"), val=("S2",), test=("S4", "S8"))
    assert {t.user for t in split.test} == {"S4", "S8"}
