"""Calibration files (the committed ones still load), a frame the plausibility gate refuses is a lost tick
for the bound and the governor too, and the vectorised offline bound equals stepping it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tipcast.benchmark.evaluate import Safety, bound_inputs, safety_columns
from tipcast.estimators import make_estimator
from tipcast.estimators.gate import PlausibilityGate
from tipcast.kinematics import split_by_user, synthetic_task
from tipcast.kinematics.schema import SCHEMA
from tipcast.safety import Governor, Limits
from tipcast.safety.bounds import BoundConfig, ConformalBound
from tipcast.safety.calibration import load_calibration, save_calibration
from tipcast.safety.conformal import calibrate
from tipcast.safety.evaluate import run_safety
from tipcast.safety.governor import PREDICTING, REJOINING, TRACKING
from tipcast.safety.offline import bound_stream, bound_stream_steps

from .helpers import stream, streams


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(11)
    return streams(rng, 3), streams(rng, 10), streams(rng, 10)


def _wide_gate(data) -> PlausibilityGate:
    """The random walks drift out of a box learned on three of them; here every genuine packet must reach
    the estimator and no output be clipped (the gate's own job is tested in tests/estimators)."""
    return PlausibilityGate.learn([s.trial for ss in data for s in ss])


@pytest.fixture(scope="module")
def dv(data):
    return make_estimator("damped-velocity").fit(data[0]).set_gate(_wide_gate(data))


ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("report", ["full", "cross-task"])
def test_committed_calibration_files_still_load(tmp_path, report):
    """Every calibration file of the committed results loads (``ref_quantiles`` and the removed variants'
    keys at their shipped values), keeps its numbers, and writes back a file that loads the same."""
    files = sorted((ROOT / "docs" / "results" / report / "calibrations").glob("*.json"))
    assert len(files) >= 12
    for f in files:
        bound, doc = load_calibration(f)
        old = doc["bound"]
        new = bound.to_dict()
        for key in ("alpha", "gamma", "power", "k_power", "gain", "tau", "lam", "feedback_horizon",
                    "scale_power", "scale_horizon", "quantiles", "sigma_default", "bins"):
            assert new[key] == old[key], (f.name, key)
        again = save_calibration(tmp_path / f.name, bound, "Knot_Tying", _split())
        assert load_calibration(again)[0].to_dict() == new


def test_older_files_load_and_removed_variants_are_refused():
    bound = load_calibration(ROOT / "docs/results/full/calibrations/damped-velocity.base.s-.protocol.json")[0]
    d = bound.to_dict()
    oldest = {k: v for k, v in d.items() if k not in ("k_power", "feedback", "carry", "scale_power",
                                                       "scale_horizon")}
    b = ConformalBound.from_dict({**oldest, "feedback": "reference", "ref_quantiles": d["quantiles"]})
    assert b.k_power == 0.0 and not b.scaled and b.feedback == "own"
    np.testing.assert_array_equal(b.quantiles, bound.quantiles)
    for key, value in (("carry", False), ("theta_at_anchor", True)):
        with pytest.raises(ValueError, match=f"{key}={value} is a variant that was removed"):
            ConformalBound.from_dict({**d, key: value})


def _split():
    return split_by_user(synthetic_task(seed=0, trials_per_user=1))


# --- gate-refused frames --------------------------------------------------------------------------------

def _forged(s, t: int):
    """``s`` with the packet of received tick ``t`` moved 20 cm off (outside the workspace box)."""
    frames = s.trial.frames.copy()
    frames[t, SCHEMA.psm_position] += 0.2
    trial = type(s.trial)(name=s.trial.name, task=s.trial.task, user=s.trial.user, frames=frames)
    return stream(trial, s.received)


def test_refused_frame_is_a_lost_tick_for_bound_and_governor(data, dv):
    _, cal, test = data
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_, BoundConfig(gamma=0.05)), cal, dv)
    s = test[1]
    rec = s.received
    t = int(np.flatnonzero(rec[20:-20] & rec[19:-21] & rec[21:-19])[0]) + 20  # received, with neighbours
    forged = _forged(s, t)
    assert dv.admitted(forged)[t] == np.False_ and dv.admitted(forged).sum() == rec.sum() - 1
    np.testing.assert_array_equal(dv.admitted(s), rec)
    # the same stream with tick t simply lost: what bound and governor must see
    lost_rec = rec.copy()
    lost_rec[t] = False
    lost = stream(s.trial, lost_rec)
    limits = Limits.from_trials([x.trial for x in data[0] + cal + test])
    a = run_safety(forged, dv, ConformalBound.from_dict(bound.to_dict()), Governor(limits))
    b = run_safety(lost, dv, ConformalBound.from_dict(bound.to_dict()), Governor(limits))
    assert not a.received[t] and a.received.sum() == rec.sum() - 1
    assert np.isfinite(a.radius[t]).all() and (a.radius[t] > 0).all()
    assert a.radius[t].max() < 0.05  # not ‖estimate − forged packet‖ (20 cm)
    assert (a.state[t] == PREDICTING).all() and np.isin(a.state[t - 1], (TRACKING, REJOINING)).all()
    for x, y in ((a.estimate, b.estimate), (a.radius, b.radius), (a.command, b.command), (a.state, b.state)):
        np.testing.assert_array_equal(x, y)
    # offline (whole streams): safety_columns with the estimator's admitted mask gives the same numbers
    safety = Safety(governor=True)
    cols_f, tr_f = safety_columns([forged], [dv.estimate(forged)], bound, safety, limits,
                                  [dv.admitted(forged)], bound_inputs(dv, [forged], bound))
    cols_l, tr_l = safety_columns([lost], [dv.estimate(lost)], bound, safety, limits, None,
                                  bound_inputs(dv, [lost], bound))
    np.testing.assert_allclose(tr_f[0].radius, a.radius, rtol=1e-12)
    np.testing.assert_allclose(tr_f[0].command, a.command, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(tr_f[0].radius, tr_l[0].radius)
    # the refused tick is scored as a lost one (it is among the lost pairs)
    assert cols_f["coverage_by_gap"]["1"]["pairs"] == cols_l["coverage_by_gap"]["1"]["pairs"]
    # without the mask the forged packet would be "received": the bound's radius there is the 20 cm jump
    _, tr_raw = safety_columns([forged], [dv.estimate(forged)], bound, safety, limits, None,
                               bound_inputs(dv, [forged], bound))
    assert tr_raw[0].radius[t].max() > 0.1


# --- the vectorised offline path ------------------------------------------------------------------------

@pytest.mark.parametrize("gamma", [0.0, 0.05])
def test_bound_stream_equals_stepping(data, dv, gamma):
    """``bound_stream`` (vectorised) gives the radii of ``reset`` + ``step`` per tick, and leaves the same θ
    for the next stream; the calibration's σ (offline) is the stepped one."""
    _, cal, test = data
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_, BoundConfig(gamma=gamma)), cal, dv)
    fast, slow = ConformalBound.from_dict(bound.to_dict()), ConformalBound.from_dict(bound.to_dict())
    for s in test[:6]:
        e, tab = dv.estimate(s), dv.lost_tables(s, bound.reference.horizon)
        np.testing.assert_array_equal(bound_stream(fast, s, e, tab), bound_stream_steps(slow, s, e, tab))
        np.testing.assert_array_equal(fast.theta, slow.theta)
    ref = ConformalBound(dv.gain_, dv.tau_).reference
    s = test[0]
    _, _, sigma1 = ref.offline(s.trial.frames, s.received)
    ref.reset()
    for t in range(len(s)):
        ref.step(s.trial.frames[t] if s.received[t] else None)
        np.testing.assert_array_equal(sigma1[t], ref.sigma[0])
