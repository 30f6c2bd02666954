"""A ``Trial`` on a uniform grid at another rate (``--rate HZ`` over several ``--data``, ``--resample``).

The same interpolation as the import grid (``grid._interp``): linear for positions, velocities and the
gripper, slerp for rotation matrices (when they are rotations: the synthetic set's may be zeros, which
are interpolated linearly), a tick within 1e-6 interval of a sample takes it as it is. A trial on the grid
already (the same rate) is returned unchanged. A trial is pause-free (the import split it at pauses), so
no pause handling is needed; velocities stay in m/s, so they are interpolated, not recomputed.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tipcast.kinematics.loader import KinematicsError
from tipcast.kinematics.recordings.grid import SNAP, _interp
from tipcast.kinematics.schema import ARMS, FIELDS, N_COLUMNS
from tipcast.kinematics.schema import field as column_slice
from tipcast.kinematics.trial import Trial


def _rotations(m: np.ndarray) -> bool:
    """Every row a proper rotation matrix (to 1e-3): slerp applies."""
    r = m.reshape(-1, 3, 3)
    return bool(np.allclose(np.linalg.det(r), 1.0, atol=1e-3))


def resample_trial(trial: Trial, rate_hz: float) -> Trial:
    """``trial`` on ticks ``k / rate_hz`` from its first to its last sample."""
    if abs(trial.rate_hz - rate_hz) <= 1e-9 * rate_hz:
        return trial
    t = np.arange(len(trial)) / trial.rate_hz
    n = int(np.floor(t[-1] * rate_hz + SNAP)) + 1
    if len(trial) < 2 or n < 2:
        raise KinematicsError(f"trial {trial.name}: {len(trial)} ticks at {trial.rate_hz:g} Hz is too short "
                              f"to resample to {rate_hz:g} Hz")
    ticks = np.arange(n) / rate_hz
    frames = np.empty((n, N_COLUMNS))
    for block in ARMS:
        for name in FIELDS:
            sl = column_slice(block, name)
            values = trial.frames[:, sl]
            kind = "rotation" if name == "rotation" and _rotations(values) else "linear"
            frames[:, sl] = _interp(t, values, ticks, 1.0 / rate_hz, kind)
    return replace(trial, frames=frames, rate_hz=float(rate_hz))
