"""The tick grid: rate from the median interval, exact samples kept, linear interpolation and slerp, pauses
split trials into segments (no segment spans a pause), resampling, and the synthetic recording at 30 Hz to
1 kHz."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from tests.recordings.helpers import path_at

from tipcast.kinematics.recordings import Recording, Track, grid
from tipcast.kinematics.recordings.grid import pause_threshold
from tipcast.kinematics.recordings.synthetic import synthetic_recordings
from tipcast.kinematics.synthetic import SyntheticConfig


def _rec(t: np.ndarray, **fields) -> Recording:
    return Recording("r1", "B", "Task", "test", {"PSM2": Track(t=t, fields={"position": path_at(t), **fields},
                                                              source="test")})


def test_on_grid_samples_pass_bit_identical() -> None:
    t = np.arange(300) / 30.0
    (seg,), rep = grid(_rec(t))
    assert rep.rate_hz == 30.0 and not rep.pauses
    np.testing.assert_array_equal(seg.columns[("psm_left", "position")], path_at(t))


def test_jittered_samples_give_the_median_rate_and_interpolate_linearly() -> None:
    rng = np.random.default_rng(1)
    t = np.sort(np.arange(2000) / 250.0 + rng.normal(0, 0.1 / 250, 2000))
    (seg,), rep = grid(_rec(t))
    assert rep.rate_hz == pytest.approx(250.0, rel=2e-3)
    assert rep.interval_std_s == pytest.approx(np.sqrt(2) * 0.1 / 250, rel=0.1)
    np.testing.assert_allclose(seg.columns[("psm_left", "position")], path_at(seg.t), atol=2e-7)  # h²/8·|x"|
    lin = np.column_stack([seg.t, 2 * seg.t, -seg.t]) * 0.01  # a linear signal is interpolated exactly
    (seg2,), _ = grid(Recording("r", "B", "T", "s", {"PSM2": Track(
        t=t, fields={"position": np.column_stack([t, 2 * t, -t]) * 0.01}, source="s")}))
    np.testing.assert_allclose(seg2.columns[("psm_left", "position")], lin, atol=1e-12)


def test_orientation_by_slerp() -> None:
    t = np.arange(0, 2.0, 0.01)
    rots = Rotation.from_rotvec(np.outer(t, [0, 0, 1.0]))  # 1 rad/s about z
    (seg,), _ = grid(_rec(t, rotation=rots.as_matrix().reshape(-1, 9)), rate_hz=33.0)
    got = Rotation.from_matrix(seg.columns[("psm_left", "rotation")].reshape(-1, 3, 3)).as_rotvec()
    np.testing.assert_allclose(got[:, 2], seg.t, atol=1e-9)


def test_slerp_equals_scipy() -> None:
    from scipy.spatial.transform import Slerp

    from tipcast.kinematics.recordings.grid import _slerp

    t = np.arange(0, 5.0, 0.1)
    rots = Rotation.random(len(t), random_state=3)
    ticks = np.arange(0, 4.9, 0.037)
    j = np.searchsorted(t, ticks, side="right")
    w = (ticks - t[j - 1]) / (t[j] - t[j - 1])
    q = rots.as_quat()
    got = Rotation.from_quat(_slerp(q[j - 1], q[j], w)).as_matrix()
    np.testing.assert_allclose(got, Slerp(t, rots)(ticks).as_matrix(), atol=1e-12)


def test_quaternion_orientation_becomes_rotation_columns() -> None:
    t = np.arange(0, 2.0, 0.01)
    quat = Rotation.from_rotvec(np.outer(t, [0, 1.0, 0])).as_quat()
    (seg,), _ = grid(_rec(t, orientation=quat), rate_hz=33.0)
    got = Rotation.from_matrix(seg.columns[("psm_left", "rotation")].reshape(-1, 3, 3)).as_rotvec()
    np.testing.assert_allclose(got[:, 1], seg.t, atol=1e-9)


def test_pauses_split_the_trial_and_no_segment_spans_one() -> None:
    t = np.arange(1000) / 100.0
    t = t[(t < 3.0) | (t > 3.5)]  # a 0.5 s pause
    t = t[(t < 7.0) | (t > 7.05)]  # 0.05 s: shorter than the threshold max(0.1 s, 5 ticks) -> interpolated
    segs, rep = grid(_rec(t))
    assert pause_threshold(100.0) == 0.1 and rep.pause_s == 0.1
    assert [s.name for s in segs] == ["r1.s1", "r1.s2"] and len(rep.pauses) == 1
    assert segs[0].t[-1] <= 3.0 + 1e-9 and segs[1].t[0] >= 3.5 - 1e-9
    for s in segs:
        assert np.diff(s.t).max() < 0.0101
    trials = [s.to_trial() for s in segs]
    assert [len(x) for x in trials] == [len(s.t) for s in segs] and trials[0].rate_hz == 100.0


def test_resampling_to_another_rate() -> None:
    t = np.arange(2500) / 250.0
    (seg,), rep = grid(_rec(t), rate_hz=30.0)
    assert rep.rate_hz == 30.0 and np.allclose(np.diff(seg.t), 1 / 30.0)
    np.testing.assert_allclose(seg.columns[("psm_left", "position")], path_at(seg.t), atol=1e-7)


@pytest.mark.parametrize("rate", [30.0, 100.0, 250.0, 1000.0])
def test_synthetic_recording_at_any_rate(rate: float) -> None:
    short = SyntheticConfig(min_frames=300, max_frames=400)  # 10-13 s
    rec = synthetic_recordings(rate, n_users=1, trials_per_user=1, masters=True, config=short)[0]
    assert set(rec.arms) == {"PSM1", "PSM2", "MTML", "MTMR"}
    segs, rep = grid(rec)
    assert rep.rate_hz == pytest.approx(rate, rel=5e-3) and len(rep.pauses) >= 1 and len(segs) == 2
    trial = segs[0].to_trial()
    assert trial.rate_hz == rep.rate_hz
    step = np.linalg.norm(np.diff(trial.psm_position[:, :3], axis=0), axis=1).max()
    assert step < 0.2 / rate  # the same motion: < 20 cm/s, whatever the rate
