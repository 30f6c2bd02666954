"""Speed augmentation: a training trial replayed faster or slower, resampled at its own rate (JIGSAWS: 30 Hz).

Why: the validation user C moves 1.5× faster than the training users on Knot_Tying, and Needle_Passing's
users 0.75× as fast, so a network trained on one task's training users meets other time scales of the same
gestures. Replaying each training trial at other speeds (positions, rotations and grippers interpolated
linearly in time, linear and angular velocities scaled by the factor) shows it those time scales
(``TrainConfig.speed_augment``; measured in ``experiments/training_data``). Linear interpolation of a
rotation matrix is not a rotation; between two 33 ms frames the error is far below the data's own noise.

Written by hand: resampling a (T, 76) array is one ``np.interp``-style gather; no augmentation library
knows which columns are velocities.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from tipcast.kinematics.schema import ARMS, N_COLUMNS, field
from tipcast.kinematics.trial import Trial

#: the columns that scale with the replay speed: every arm's linear and angular velocity
VELOCITY_COLUMNS = np.concatenate([np.arange(N_COLUMNS)[field(a, f)] for a in ARMS
                                   for f in ("linear_velocity", "angular_velocity")])


def time_scaled(trial: Trial, factor: float) -> Trial:
    """``trial`` played ``factor`` times as fast (< 1: slower, more frames), named ``<name>_x<100·factor>``
    (its own loss traces: a trace is drawn from the trial's name)."""
    if not 0.25 <= factor <= 4.0:
        raise ValueError(f"time_scaled: factor must be in [0.25, 4], got {factor}")
    T = len(trial)
    t = np.arange(0.0, T - 1 + 1e-9, factor)
    i0 = np.floor(t).astype(int)
    i1 = np.minimum(i0 + 1, T - 1)
    f = (t - i0)[:, None]
    frames = (1.0 - f) * trial.frames[i0] + f * trial.frames[i1]
    frames[:, VELOCITY_COLUMNS] *= factor
    return dataclasses.replace(trial, name=f"{trial.name}_x{round(100 * factor)}", frames=frames)


def speed_augmented(trials: Sequence[Trial], factors: Sequence[float]) -> list[Trial]:
    """``trials`` and their replays at each of ``factors``, ordered by factor (1 = the trials themselves)."""
    out: list[Trial] = []
    for s in sorted({1.0, *(float(x) for x in factors)}):
        out += list(trials) if s == 1.0 else [time_scaled(t, s) for t in trials]
    return out
