"""The online update checks the reference's shadows against the reference's own quantiles (issue 11), and a
frame the plausibility gate refuses is a lost tick for the bound and the governor too."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tipcast.benchmark.evaluate import Safety, safety_columns
from tipcast.estimators import make_estimator
from tipcast.estimators.base import Estimator
from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.estimators.gate import PlausibilityGate
from tipcast.kinematics import split_by_user, synthetic_task
from tipcast.kinematics.schema import SCHEMA
from tipcast.safety import Governor, Limits
from tipcast.safety.bounds import ConformalBound
from tipcast.safety.calibration import load_calibration, save_calibration
from tipcast.safety.conformal import calibrate, calibration_scores, reference_errors
from tipcast.safety.evaluate import SafetyTrace, interval_metrics, run_safety
from tipcast.safety.governor import PREDICTING, REJOINING, TRACKING
from tipcast.safety.offline import bound_stream, bound_stream_steps

from .helpers import stream, streams


class HalfTheReference(Estimator):
    """Test-only oracle: on lost ticks, halfway between damped velocity's forecast and the truth, so its
    errors are exactly half the reference's (``estimate`` only; it reads the truth)."""

    name = "half-the-reference"

    def __init__(self, gain: float = 1.0, tau: float = 8.0) -> None:
        self.gain, self.tau = gain, tau

    def _fit(self, streams):
        return {"dv_": DampedVelocity(gain=self.gain, tau=self.tau).fit(streams)}

    def _reset(self) -> None:
        return None

    def _step(self, frame, features):  # pragma: no cover - never stepped here
        raise NotImplementedError

    def _estimate(self, s):
        truth = s.truth
        return truth + 0.5 * (self.dv_._estimate(s) - truth)  # the bare law: no gate of its own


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


def _theta_after(bound: ConformalBound, ss, ests) -> tuple[np.ndarray, float]:
    """θ after running a fresh copy of ``bound`` through the streams ``ss`` (estimates ``ests``) one after
    the other (θ carried), and the lost-tick coverage."""
    b = ConformalBound.from_dict(bound.to_dict())
    trs = [SafetyTrace(e, bound_stream(b, s, e), e, np.zeros((len(s), 2)))
           for s, e in zip(ss, ests, strict=True)]
    cov = interval_metrics([s.truth for s in ss], trs, [s.received for s in ss])["coverage_lost"]
    return b.theta.copy(), cov


def test_damped_velocity_quantile_sets_coincide_and_radii_do_not_move(data, dv):
    """For damped velocity the reference *is* the estimator: the two quantile sets agree to rounding and
    the online bound's radii are those of the old check (estimator quantiles) on every tick."""
    _, cal, test = data
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_, feedback="reference", gamma=0.05), cal, dv)
    assert bound.ref_quantiles is not None
    np.testing.assert_allclose(bound.ref_quantiles, bound.quantiles, rtol=1e-9)
    k, err, _, _ = calibration_scores(bound, cal, dv)
    np.testing.assert_allclose(reference_errors(bound, cal, dv), err, rtol=1e-9, atol=1e-15)
    old = ConformalBound.from_dict({**bound.to_dict(), "ref_quantiles": None})
    for s in test:
        e = dv.estimate(s)
        np.testing.assert_allclose(bound_stream(bound, s, e), bound_stream(old, s, e), rtol=1e-9)


def test_estimator_twice_as_good_no_longer_inflates_theta(data):
    """Errors half the reference's: checked against the estimator's own quantiles (the old way) the
    reference's shadows miss far too often, θ climbs by about log 2 and the bound over-covers; checked
    against the reference's quantiles θ is exactly the θ of damped velocity bounding itself (it measures the
    stream's difficulty on the reference, whatever is bounded) and coverage stays near 95 %."""
    train, cal, test = data
    half = HalfTheReference(1.0, 8.0).fit(train).set_gate(_wide_gate(data))
    ests = [half.estimate(s) for s in test]
    bound = calibrate(ConformalBound(1.0, 8.0, gamma=0.05, carry=True, feedback="reference"), cal, half)
    np.testing.assert_allclose(bound.ref_quantiles, 2 * bound.quantiles, rtol=1e-9)  # twice the errors
    theta_new, cov_new = _theta_after(bound, test, ests)
    theta_old, cov_old = _theta_after(ConformalBound.from_dict({**bound.to_dict(), "ref_quantiles": None}),
                                      test, ests)
    ref = DampedVelocity(gain=1.0, tau=8.0).fit(train).set_gate(_wide_gate(data))
    ref_bound = calibrate(ConformalBound(1.0, 8.0, gamma=0.05, carry=True, feedback="reference"), cal, ref)
    theta_ref, _ = _theta_after(ref_bound, test, [ref.estimate(s) for s in test])
    np.testing.assert_allclose(theta_new, theta_ref, rtol=0, atol=1e-12)
    short = slice(0, 5)  # the bins 1..5, which the walks' bursts fill
    assert theta_old[short].mean() - theta_new[short].mean() > 0.5  # log 2 = 0.69 of needless inflation
    assert cov_old > 0.975
    assert 0.92 <= cov_new <= 0.975


def test_old_calibration_file_without_reference_quantiles_still_loads(tmp_path, data, dv):
    """A calibration.json written before ``ref_quantiles`` existed loads and checks against ``quantiles``."""
    _, cal, test = data
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_, feedback="reference", gamma=0.05), cal, dv)
    d = bound.to_dict()
    assert json.loads(json.dumps(d))["ref_quantiles"] == [float(q) for q in bound.ref_quantiles]
    path = tmp_path / "calibration.json"
    save_calibration(path, bound, "Test", split_by_user(synthetic_task(seed=0, trials_per_user=1)))
    doc = json.loads(path.read_text())
    del doc["bound"]["ref_quantiles"]
    path.write_text(json.dumps(doc))
    old, _ = load_calibration(path)
    assert old.ref_quantiles is None
    assert "ref_quantiles" in old.to_dict() and old.to_dict()["ref_quantiles"] is None
    same = ConformalBound.from_dict({**d, "ref_quantiles": d["quantiles"]})
    s = test[0]
    e = dv.estimate(s)
    np.testing.assert_array_equal(bound_stream(old, s, e), bound_stream(same, s, e))


# --- gate-refused frames --------------------------------------------------------------------------------

def _forged(s, t: int):
    """``s`` with the packet of received tick ``t`` moved 20 cm off (outside the workspace box)."""
    frames = s.trial.frames.copy()
    frames[t, SCHEMA.psm_position] += 0.2
    trial = type(s.trial)(name=s.trial.name, task=s.trial.task, user=s.trial.user, frames=frames)
    return stream(trial, s.received)


def test_refused_frame_is_a_lost_tick_for_bound_and_governor(data, dv):
    _, cal, test = data
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_, feedback="reference", gamma=0.05, carry=False),
                      cal, dv)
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
                                  [dv.admitted(forged)])
    cols_l, tr_l = safety_columns([lost], [dv.estimate(lost)], bound, safety, limits)
    np.testing.assert_allclose(tr_f[0].radius, a.radius, rtol=1e-12)
    np.testing.assert_allclose(tr_f[0].command, a.command, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(tr_f[0].radius, tr_l[0].radius)
    # the refused tick is scored as a lost one (it is among the lost pairs)
    assert cols_f["coverage_by_gap"]["1"]["pairs"] == cols_l["coverage_by_gap"]["1"]["pairs"]
    # without the mask the forged packet would be "received": the bound's radius there is the 20 cm jump
    _, tr_raw = safety_columns([forged], [dv.estimate(forged)], bound, safety, limits)
    assert tr_raw[0].radius[t].max() > 0.1


# --- the vectorised offline path ------------------------------------------------------------------------

@pytest.mark.parametrize("gamma, carry, at_anchor", [
    (0.0, True, False), (0.05, False, False), (0.05, True, False), (0.05, False, True), (0.05, True, True)])
def test_bound_stream_equals_stepping(data, dv, gamma, carry, at_anchor):
    """``bound_stream`` (vectorised) gives the radii of ``reset`` + ``step`` per tick, and leaves the same θ
    for the next stream; the calibration's σ (offline) is the stepped one."""
    _, cal, test = data
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_, feedback="reference", gamma=gamma, carry=carry,
                                     theta_at_anchor=at_anchor), cal, dv)
    fast, slow = ConformalBound.from_dict(bound.to_dict()), ConformalBound.from_dict(bound.to_dict())
    for s in test[:6]:
        e = dv.estimate(s)
        np.testing.assert_array_equal(bound_stream(fast, s, e), bound_stream_steps(slow, s, e))
        np.testing.assert_array_equal(fast.theta, slow.theta)
    ref = ConformalBound(dv.gain_, dv.tau_).reference
    s = test[0]
    _, _, sigma1 = ref.offline(s.trial.frames, s.received)
    ref.reset()
    for t in range(len(s)):
        ref.step(s.trial.frames[t] if s.received[t] else None)
        np.testing.assert_array_equal(sigma1[t], ref.sigma[0])
