"""Several ``--data`` (kinematics.sources): clashing users kept apart, one rate (refused or resampled),
splits by flag, by a manifest's ``split`` and by trial for a recording without users."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from tests.recordings.datasets import make_dataset

from tipcast.kinematics import KinematicsError, load_task, split_by_user
from tipcast.kinematics.recordings.resample import resample_trial
from tipcast.kinematics.sources import load_sources, pooled, split_sources


def test_one_jigsaws_root_is_todays_split(jigsaws_root: Path) -> None:
    trials = load_task(jigsaws_root, "Knot_Tying")
    old = split_by_user(trials)
    new = split_sources(load_sources([jigsaws_root], ["Knot_Tying"]))
    assert new.users == old.users
    for part in ("train", "val", "test"):
        assert [t.name for t in getattr(new, part)] == [t.name for t in getattr(old, part)]
        assert all(np.array_equal(a.frames, b.frames) for a, b in zip(getattr(new, part), getattr(old, part),
                                                                     strict=True))


def test_two_tasks_of_one_root_share_users(jigsaws_root: Path) -> None:
    sources = load_sources([jigsaws_root], ["Knot_Tying", "Needle_Passing"])
    users = {t.user for t in pooled(sources)}
    assert users <= set("BCDEFGHI")  # the same surgeons: no prefix
    split = split_sources(sources)
    assert split.users.val == ("C",) and {t.task for t in split.val} == {"Knot_Tying", "Needle_Passing"}


def test_clashing_users_are_prefixed_and_split_per_source(tmp_path: Path, caplog) -> None:
    a = make_dataset(tmp_path / "labA", users="BCDEF")
    b = make_dataset(tmp_path / "labB", users="BCDXY")
    with caplog.at_level(logging.WARNING):
        sources = load_sources([a.parent / "out", b], ["Knot_Tying"])
    assert "also in another --data" in caplog.text
    users = sorted({t.user for t in pooled(sources)})
    assert "B" not in users and "X" not in users and "out1:B" in users and "out2:X" in users
    split = split_sources(sources)
    # each source split by position on its own ids, then pooled
    assert split.users.val == ("out1:C", "out2:C")
    assert not set(split.users.train) & set(split.users.test)
    assert len({t.name for t in pooled(sources)}) == 10  # trial names kept apart too


def test_different_rates_refused_or_resampled(tmp_path: Path) -> None:
    a = make_dataset(tmp_path / "a", rate=30.0)
    b = make_dataset(tmp_path / "b", rate=100.0, seconds=4.0)
    with pytest.raises(KinematicsError, match=r"different rates \(out1 30 Hz, out2 100 Hz\).*--rate"):
        load_sources([a, b])
    sources = load_sources([a, b], rate_hz=50.0)
    assert {t.rate_hz for t in pooled(sources)} == {50.0}
    assert len(sources[1].trials[0]) == 200  # 0 .. 3.98 s at 50 Hz (the last sample 3.99 s): none made up


def test_resample_round_trip_keeps_the_samples() -> None:
    from tipcast.kinematics import synthetic_task

    trial = synthetic_task()[0]
    assert resample_trial(trial, trial.rate_hz) is trial
    up = resample_trial(trial, 2 * trial.rate_hz)
    assert len(up) == 2 * len(trial) - 1
    back = resample_trial(up, trial.rate_hz)
    np.testing.assert_allclose(back.frames, trial.frames, atol=1e-12)


def test_flag_split_and_unknown_user(tmp_path: Path) -> None:
    sources = load_sources([make_dataset(tmp_path, users="BCDEFG")])
    split = split_sources(sources, test_users=["G"], val_users=["B"])
    assert split.users.test == ("G",) and split.users.val == ("B",)
    assert split.users.train == ("C", "D", "E", "F")
    with pytest.raises(KinematicsError, match=r"--test-users: unknown user 'Z'; users present: B, C, D, E"):
        split_sources(sources, test_users=["Z"], val_users=["B"])
    with pytest.raises(KinematicsError, match="go together"):
        split_sources(sources, test_users=["G"])
    with pytest.raises(KinematicsError, match="is in both"):
        split_sources(sources, test_users=["G"], val_users=["G"])


def test_manifest_split_is_used(tmp_path: Path) -> None:
    ds = make_dataset(tmp_path, users="BCDEFG", split={"test": ["B"], "val": ["G"]})
    split = split_sources(load_sources([ds]))
    assert split.users.test == ("B",) and split.users.val == ("G",)
    bad = make_dataset(tmp_path / "bad", users="BCD", split={"test": ["Q"], "val": ["B"]})
    with pytest.raises(KinematicsError, match="manifest split: --test-users: unknown user 'Q'"):
        split_sources(load_sources([bad]))


def test_no_users_split_by_trial(tmp_path: Path, caplog) -> None:
    ds = make_dataset(tmp_path, users="")
    sources = load_sources([ds])
    assert {t.user for t in pooled(sources)} == {""}
    with caplog.at_level(logging.WARNING):
        split = split_sources(sources)
    assert "split by trial" in caplog.text
    names = [t.name for part in (split.train, split.val, split.test) for t in part]
    assert sorted(names) == sorted(t.name for t in pooled(sources)) and len(set(names)) == len(names)
    assert split.users.val == ("runb",) and split.users.test == ("rund", "rune")


def test_same_folder_twice(tmp_path: Path) -> None:
    ds = make_dataset(tmp_path)
    with pytest.raises(KinematicsError, match="given twice"):
        load_sources([ds, ds])


def test_import_writes_the_split(tmp_path: Path) -> None:
    from tests.recordings.helpers import path_at, write_csv
    from typer.testing import CliRunner

    from tipcast.cli.main import app

    src = tmp_path / "src"
    src.mkdir()
    t = np.arange(90) / 30.0
    for k, user in enumerate("BCDEF"):
        write_csv(src / f"{user}_{k + 1:03d}.csv", t, {"PSM1": path_at(t + k)})
    base = ["import", str(src), "--names", "{user}_{rep}", "--out"]
    res = CliRunner().invoke(app, [*base, str(tmp_path / "ds"), "--test-users", "F", "--val-users", "B"])
    assert res.exit_code == 0, res.output
    split = split_sources(load_sources([tmp_path / "ds"]))
    assert split.users.test == ("F",) and split.users.val == ("B",)
    res = CliRunner().invoke(app, [*base, str(tmp_path / "ds2"), "--test-users", "Q", "--val-users", "B"])
    assert res.exit_code == 2 and "unknown user 'Q'; users imported: B, C, D, E, F" in res.output
    assert len(res.output.strip().splitlines()) == 1
