"""Speed augmentation: a replay at another speed is the same path, its velocities scaled, its own name."""

from __future__ import annotations

import numpy as np
import pytest
from tests.training.test_multitask import _config, _task

from tipcast.kinematics import SCHEMA, split_by_user, synthetic_task
from tipcast.kinematics.augment import VELOCITY_COLUMNS, speed_augmented, time_scaled
from tipcast.neural.checkpoint import BEST, load_checkpoint
from tipcast.training.config import TrainConfig
from tipcast.training.trainer import train


def test_a_replay_is_the_same_path_at_another_speed() -> None:
    trial = synthetic_task(seed=0, n_users=1, trials_per_user=1)[0]
    T = len(trial)
    slow, fast = time_scaled(trial, 0.5), time_scaled(trial, 2.0)
    assert len(slow) == 2 * (T - 1) + 1 and len(fast) == (T - 1) // 2 + 1
    assert slow.name == f"{trial.name}_x50" and fast.name == f"{trial.name}_x200"
    assert slow.user == trial.user and slow.task == trial.task
    np.testing.assert_array_equal(slow.frames[::2, :12], trial.frames[:, :12])  # every frame kept
    np.testing.assert_allclose(slow.frames[1::2, :12], 0.5 * (trial.frames[:-1, :12] + trial.frames[1:, :12]))
    np.testing.assert_allclose(fast.frames[:, VELOCITY_COLUMNS], 2.0 * trial.frames[::2][:, VELOCITY_COLUMNS])
    # the velocity columns are every arm's linear and angular velocity: 4 arms × 6
    assert len(VELOCITY_COLUMNS) == 24 and set(SCHEMA.psm_velocity) <= set(VELOCITY_COLUMNS)
    # the replayed path's per-tick steps are the original's scaled (the same path, a different time scale)
    step = np.linalg.norm(np.diff(trial.psm_position, axis=0), axis=1).mean()
    assert np.linalg.norm(np.diff(slow.psm_position, axis=0), axis=1).mean() == pytest.approx(step / 2)
    with pytest.raises(ValueError, match="factor"):
        time_scaled(trial, 10.0)


def test_augmented_set_and_config() -> None:
    trials = synthetic_task(seed=0, n_users=2, trials_per_user=1)
    out = speed_augmented(trials, (1.5, 0.75))
    assert [t.name for t in out] == ([f"{t.name}_x75" for t in trials] + [t.name for t in trials]
                                     + [f"{t.name}_x150" for t in trials])
    assert speed_augmented(trials, ()) == list(trials)
    assert TrainConfig(speed_augment=(0.75, 1.33)).speed_augment == (0.75, 1.33)
    with pytest.raises(ValueError, match="speed_augment"):
        TrainConfig(speed_augment=(0.1,))


def test_training_sees_the_replays(tmp_path) -> None:
    """A run with speed_augment trains on the replays too: its checkpoint differs from the plain run's,
    and its config records the factors."""
    split = split_by_user(_task(0, "SynA"))
    plain = train(_config(), split.train, split.val, tmp_path / "plain", resume=False, progress=False)
    aug = train(_config(speed_augment=(0.8,)), split.train, split.val, tmp_path / "aug", resume=False,
                progress=False)
    assert plain.history[-1]["loss"] != aug.history[-1]["loss"]
    assert load_checkpoint(tmp_path / "aug" / BEST)["config"]["speed_augment"] == [0.8]
