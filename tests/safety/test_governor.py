"""The governor: never a broken limit whatever arrives (hypothesis); rejoin converges; holding rests."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tipcast.kinematics.trial import Trial
from tipcast.safety.governor import HOLDING, REJOINING, TRACKING, Governor, Limits, count_violations

LIMITS = Limits(step=[0.003, 0.004], speed=[0.08, 0.12], accel=[1.5, 1.8],
                lo=[-0.02, 0.0, -0.06, 0.02, 0.0, -0.12], hi=[0.09, 0.08, 0.03, 0.16, 0.08, -0.01])

coord = st.one_of(st.floats(-1e300, 1e300, allow_nan=False), st.floats(-0.2, 0.2), st.just(np.inf))
tick = st.tuples(st.lists(coord, min_size=6, max_size=6),
                 st.lists(st.one_of(st.floats(0, 1e300, allow_nan=False), st.just(np.nan)), min_size=2,
                          max_size=2),
                 st.booleans())


@settings(max_examples=150, deadline=None)
@given(st.lists(tick, min_size=1, max_size=120), st.floats(0.0, 0.1))
def test_command_never_breaks_a_limit(ticks, r_max):
    gov = Governor(LIMITS, r_max=r_max)
    cmds, started = [], False
    for est, rad, received in ticks:
        cmd, state = gov.step(np.array(est), np.array(rad), received)
        started = started or bool(np.all(state != 0))
        if started:
            cmds.append(cmd)
            assert np.all(np.isfinite(cmd))
    if cmds:
        assert count_violations(np.array(cmds), LIMITS) == 0


def test_rejoin_converges_to_a_far_packet_within_limits():
    gov = Governor(LIMITS)
    start = np.array([0.0, 0.04, 0.0, 0.05, 0.04, -0.05])
    far = start + np.array([0.05, -0.03, 0.02, 0.06, 0.02, 0.03])  # ~6 cm away: many ticks at the limits
    cmds, states = [gov.step(start, np.zeros(2), True)[0]], []
    for _ in range(200):
        c, s = gov.step(far, np.zeros(2), True)
        cmds.append(c)
        states.append(s)
    assert count_violations(np.array(cmds), LIMITS) == 0
    assert np.all(states[0] == REJOINING)
    np.testing.assert_allclose(cmds[-1], far, atol=1e-12)
    assert np.all(states[-1] == TRACKING)


def test_holding_brakes_to_rest():
    gov = Governor(LIMITS, r_max=0.01)
    x = np.array([0.0, 0.04, 0.0, 0.05, 0.04, -0.05])
    cmds = []
    for t in range(40):  # moving at 2 mm / tick, received
        cmds.append(gov.step(x + 0.002 * t, np.zeros(2), True)[0])
    for _ in range(40):  # lost with a huge radius: hold
        c, s = gov.step(x + 1.0, np.full(2, 0.05), False)
        cmds.append(c)
        assert np.all(s == HOLDING)
    cmds = np.array(cmds)
    assert count_violations(cmds, LIMITS) == 0
    np.testing.assert_array_equal(cmds[-1], cmds[-2])  # at rest


def test_limits_from_trials_and_plain_data():
    rng = np.random.default_rng(0)
    from .helpers import walk_trial

    trials = [walk_trial(rng, 300, f"T_B00{i}") for i in range(3)]
    lim = Limits.from_trials(trials)
    pos = np.concatenate([t.psm_position for t in trials])
    assert np.all(lim.lo < pos.min(axis=0)) and np.all(lim.hi > pos.max(axis=0))
    steps = np.linalg.norm(np.diff(trials[0].psm_position, axis=0).reshape(-1, 2, 3), axis=-1)
    assert np.all(lim.step <= steps.max(axis=0) * 1.5) and np.all(lim.step > np.median(steps, axis=0))
    # one ε_sync for both arms (the study's): the larger arm's p99.9; per arm on request
    per_arm = Limits.from_trials(trials, shared_step=False)
    assert lim.step[0] == lim.step[1] == per_arm.step.max() and per_arm.step[0] != per_arm.step[1]
    assert Limits.from_dict(lim.to_dict()).to_dict() == lim.to_dict()
    # the truth itself breaks its own p99.9 limits now and then: the counter is not trivially zero
    assert count_violations(np.concatenate([t.psm_position for t in trials]), lim) > 0


def test_rejoin_plans_toward_the_moving_target():
    """A target moving at 1.5 mm/tick, met 8 mm behind: the command closes the gap within the limits
    and then rides the target exactly (no lag left)."""
    gov = Governor(LIMITS)
    v = np.array([0.0015, 0.0, 0.0, 0.0015, 0.0, 0.0])
    x0 = np.array([-0.015, 0.04, 0.0, 0.05, 0.04, -0.05])  # stays inside the box throughout
    for t in range(5):  # tracking at the target's speed
        gov.step(x0 + v * t, np.zeros(2), True)
    cmds, gaps = [], []
    for t in range(5, 50):  # the target jumps 8 mm ahead (a packet after an outage) and moves on
        x = x0 + v * t + np.array([0.008, 0.0, 0.0, 0.008, 0.0, 0.0])
        c, s = gov.step(x, np.zeros(2), True)
        cmds.append(c)
        gaps.append(np.abs(c - x).max())
    assert count_violations(np.array(cmds), LIMITS) == 0
    assert gaps[0] > 1e-3 and max(gaps[-20:]) < 1e-9  # rejoined, then exactly on the moving target
    assert int(np.argmax(np.array(gaps) < 1e-9)) < 15


def _circle_trial(rate_hz: float, seconds: float = 6.0) -> Trial:
    """Both arms on a circle of 2 cm at 0.5 Hz (speed 2π·0.02·0.5 ≈ 63 mm/s), sampled at ``rate_hz``."""
    from tipcast.kinematics.schema import N_COLUMNS, SCHEMA

    t = np.arange(round(seconds * rate_hz)) / rate_hz
    w = 2 * np.pi * 0.5
    xyz = np.stack([0.02 * np.cos(w * t), 0.02 * np.sin(w * t), 0.0 * t], axis=1)
    frames = np.zeros((len(t), N_COLUMNS))
    frames[:, SCHEMA.psm_position] = np.hstack([xyz, xyz + 0.1])
    return Trial(name="T_B001", task="Test", user="B", frames=frames, rate_hz=rate_hz)


def test_speed_and_acceleration_are_per_second_at_any_rate():
    """The same motion in seconds gives the same v_max (m/s) and a_max (m/s²) at 30 and 250 Hz, and a
    governor at either rate lets a target at twice v_max move at v_max m/s, not v_max per 1/30 s."""
    speed = 2 * np.pi * 0.02 * 0.5
    for rate in (30.0, 250.0):
        lim = Limits.from_trials([_circle_trial(rate)])
        assert lim.rate_hz == rate and lim.dt == 1 / rate
        np.testing.assert_allclose(lim.speed, speed, rtol=0.02)  # a chord per tick: a little under
        np.testing.assert_allclose(lim.accel, speed * 2 * np.pi * 0.5, rtol=0.02)
        capped = Limits(step=[1.0, 1.0], speed=[0.05, 0.05], accel=[10.0, 10.0], lo=[-1.0] * 6, hi=[1.0] * 6,
                        rate_hz=rate)
        gov = Governor(capped)
        n = round(2.0 * rate)
        cmds = np.array([gov.step(np.full(6, 0.1 * i / rate), np.zeros(2), True)[0] for i in range(n)])
        v = np.linalg.norm(np.diff(cmds, axis=0)[:, :3], axis=1) * rate  # m/s
        np.testing.assert_allclose(v[-10:], 0.05, rtol=1e-4)  # the bisection: within 2^-14
        assert count_violations(cmds, capped) == 0
    # a file written before the rate was recorded is JIGSAWS' 30 Hz; the rate travels in to_dict
    old = {k: v for k, v in LIMITS.to_dict().items() if k != "rate_hz"}
    assert Limits.from_dict(old).rate_hz == 30.0
    assert Limits.from_dict(capped.to_dict()).rate_hz == 250.0


def test_start_at_rests_at_the_given_command():
    gov = Governor(LIMITS)
    gov.start_at(np.array([0.0, 0.04, 0.0, 0.05, 0.04, -0.05]))
    c, s = gov.step(np.array([0.001, 0.04, 0.0, 0.05, 0.04, -0.05]), np.zeros(2), True)
    assert s[0] in (TRACKING, REJOINING) and abs(c[0]) <= LIMITS.accel[0] * LIMITS.dt**2 + 1e-12
