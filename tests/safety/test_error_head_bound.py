"""The bound with an error head's scales (``scale_power`` β_s > 0): radius × s(min(k, H_s))^β_s.

- the vectorised ``bound_stream`` equals the tick-by-tick ``step`` bit for bit, online update on;
- the radius scales exactly as s^β_s, and the growth with k is max(k / H_s, 1)^ρ;
- it stays causal; missing or misshapen scales, and a head asked of an estimator without one, are clear
  errors; the calibration file round-trips (older files load without a head).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tipcast.estimators import make_estimator
from tipcast.network.stream import frames_since_received, last_received_index
from tipcast.safety.bounds import BoundConfig, ConformalBound
from tipcast.safety.conformal import calibrate
from tipcast.safety.offline import bound_stream, bound_stream_steps

from .helpers import changed_after, streams

torch.set_num_threads(1)
HS = 8  # the head's steps


def _scales(s, seed: int = 0) -> np.ndarray:
    """Positive per-anchor scales (T, HS, 2), growing with the step, NaN where no packet arrived."""
    rng = np.random.default_rng(seed)
    out = 1e-3 * np.exp(rng.normal(0.0, 0.5, size=(len(s), 1, 2))) * np.linspace(1, 3, HS)[None, :, None]
    out[~s.received] = np.nan
    return out


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(5)
    dv = make_estimator("damped-velocity").fit(streams(rng, 2, T=200))
    bound = ConformalBound(dv.gain_, dv.tau_, BoundConfig(scale_power=0.5, scale_horizon=HS, gamma=0.05),
                           quantiles=np.linspace(1.0, 3.0, 11), sigma_default=np.full(2, 1e-3))
    return dv, bound, streams(rng, 3, T=260)


def test_vectorised_equals_steps(setup):
    dv, bound, ss = setup
    H = bound.reference.horizon
    d = bound.to_dict()
    for i, s in enumerate(ss):
        e, sc, tab = dv.estimate(s), _scales(s, i), dv.lost_tables(s, H)
        fast = bound_stream(ConformalBound.from_dict(d), s, e, tab, sc)
        slow = bound_stream_steps(ConformalBound.from_dict(d), s, e, tab, sc)
        np.testing.assert_array_equal(fast, slow)
        assert np.isfinite(fast[~s.received & (last_received_index(s.received) >= 0)]).all()


def test_radius_is_s_to_the_beta_and_grows_past_the_head(setup):
    dv, bound, ss = setup
    static = ConformalBound.from_dict({**bound.to_dict(), "gamma": 0.0})
    s = ss[0]
    e, sc, tab = dv.estimate(s), _scales(s), dv.lost_tables(s, bound.reference.horizon)
    r1, r4 = bound_stream(static, s, e, tab, sc), bound_stream(static, s, e, tab, 4 * sc)
    lost = frames_since_received(s.received) >= 1
    np.testing.assert_allclose(r4[lost], 2.0 * r1[lost], rtol=1e-12)  # 4^0.5
    # k ≤ H_s: no k^ρ factor on top of the head; k > H_s: (k / H_s)^ρ
    assert static.k_factor(HS) == 1.0 and static.k_factor(1) == 1.0
    np.testing.assert_allclose(static.k_factor(2 * HS), 2.0 ** static.k_power)
    plain = ConformalBound.from_dict({**bound.to_dict(), "scale_power": 0.0})
    np.testing.assert_allclose(plain.k_factor(4), 4.0 ** plain.k_power)


def test_causal(setup):
    dv, bound, ss = setup
    s = ss[1]
    H = bound.reference.horizon
    r = bound_stream(ConformalBound.from_dict(bound.to_dict()), s, dv.estimate(s), dv.lost_tables(s, H),
                     _scales(s))
    for cut in (60, 150):
        s2 = changed_after(s, cut)
        sc2 = _scales(s2, seed=9)
        sc2[: cut + 1] = _scales(s)[: cut + 1]
        r2 = bound_stream(ConformalBound.from_dict(bound.to_dict()), s2, dv.estimate(s2),
                          dv.lost_tables(s2, H), sc2)
        np.testing.assert_array_equal(r[: cut + 1], r2[: cut + 1])


def test_clear_errors_and_round_trip(setup):
    dv, bound, ss = setup
    s = ss[0]
    e, tab = dv.estimate(s), dv.lost_tables(s, bound.reference.horizon)
    with pytest.raises(ValueError, match="error scales"):
        bound_stream(ConformalBound.from_dict(bound.to_dict()), s, e, tab)
    b = ConformalBound.from_dict(bound.to_dict())
    t0 = int(np.flatnonzero(s.received)[0])
    b.step(s.trial.frames[t0], e[t0], tab[t0], np.ones((HS + 1, 2)))
    with pytest.raises(ValueError, match="error scales of shape"):
        b.prepare()
    with pytest.raises(ValueError, match="scale_horizon"):
        ConformalBound(dv.gain_, dv.tau_, BoundConfig(scale_power=0.5))
    with pytest.raises(ValueError, match="has no error head"):
        calibrate(ConformalBound(dv.gain_, dv.tau_, BoundConfig(scale_power=0.5, scale_horizon=HS)), ss[:1],
                  dv)
    again = ConformalBound.from_dict(bound.to_dict())
    assert again.scale_power.tolist() == [0.5] * 11 and again.scale_horizon == HS
    old = {k: v for k, v in bound.to_dict().items() if k not in ("scale_power", "scale_horizon")}
    assert not ConformalBound.from_dict(old).scaled
