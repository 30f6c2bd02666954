"""The built-in synthetic *recording*: the synthetic trials at any rate, sampled the way a robot logs them.

``synthetic_recordings(rate_hz)`` takes ``synthetic_task`` at ``rate_hz`` as the true motion and records it
with what real logs have: per-arm clocks with jitter (sample times ``i / rate + N(0, jitter / rate)``,
sorted), the values linearly interpolated from the true motion at those times, and pauses (no sample for
``pause_s`` seconds, the operator off the pedal). Arms ``PSM1``, ``PSM2`` and, with ``masters``, ``MTML``,
``MTMR``. Gridding the result (``grid``) gives back trials at ``rate_hz``, split at the pauses: the tests
and ``experiments/rates`` cover 30 Hz to 1 kHz with no data.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tipcast.kinematics.recordings.recording import Recording, Track
from tipcast.kinematics.schema import field
from tipcast.kinematics.synthetic import SyntheticConfig, synthetic_task

ARMS = {"PSM2": "psm_left", "PSM1": "psm_right", "MTML": "master_left", "MTMR": "master_right"}  # dVRK's
FIELDS = ("position", "linear_velocity")


def _sample(frames: np.ndarray, block: str, t: np.ndarray, rate_hz: float) -> dict[str, np.ndarray]:
    """The block's fields at times ``t`` (s), linearly interpolated from frames at ``k / rate_hz``."""
    x = t * rate_hz
    j = np.clip(np.floor(x).astype(int), 0, len(frames) - 2)
    w = (x - j)[:, None]
    out = {}
    for name in FIELDS:
        cols = frames[:, field(block, name)]
        out[name] = cols[j] + w * (cols[j + 1] - cols[j])
    return out


def synthetic_recordings(rate_hz: float = 30.0, seed: int = 0, n_users: int = 8, trials_per_user: int = 4,
                         jitter: float = 0.1, pauses: int = 1, pause_s: float = 0.5, masters: bool = False,
                         config: SyntheticConfig | None = None) -> list[Recording]:
    """Recordings of the synthetic trials at ``rate_hz``: ``jitter`` is the clock noise's std in intervals,
    ``pauses`` the number of pauses per trial (each ``pause_s`` long, at random places)."""
    cfg = replace(config or SyntheticConfig(), rate_hz=rate_hz, decimals=9)
    recordings = []
    for trial in synthetic_task(seed=seed, n_users=n_users, trials_per_user=trials_per_user, config=cfg):
        rng = np.random.default_rng([seed, sum(map(ord, trial.name))])
        end = (len(trial) - 1) / rate_hz
        holes = [(a, a + pause_s) for a in np.sort(rng.uniform(0.2 * end, 0.8 * end - pause_s, pauses))]
        arms = {}
        for arm, block in ARMS.items():
            if arm.startswith("MTM") and not masters:
                continue
            t = np.arange(len(trial)) / rate_hz + rng.normal(0, jitter / rate_hz, len(trial))
            t = np.sort(np.clip(t, 0.0, end))
            for a, b in holes:
                t = t[(t < a) | (t > b)]
            arms[arm] = Track(t=t, fields=_sample(trial.frames, block, t, rate_hz),
                              source=f"synthetic:{trial.name}")
        recordings.append(Recording(trial.name, trial.user, trial.task, f"synthetic:{trial.name}", arms))
    return recordings
