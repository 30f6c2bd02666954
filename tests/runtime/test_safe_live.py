"""The safe output in the live path: estimate + radius + governor per tick (issue 11, live half)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from tests.runtime.helpers import cover, random_stream
from tests.runtime.test_streaming import arrival_schedule

from tipcast.estimators import make_estimator
from tipcast.kinematics.schema import SCHEMA
from tipcast.kinematics.splits import split_by_user
from tipcast.kinematics.synthetic import synthetic_task
from tipcast.protocol.streams import fit_streams
from tipcast.runtime.packet import encode
from tipcast.runtime.receiver import Receiver
from tipcast.runtime.session import calibrate_live
from tipcast.runtime.streaming import LiveSafety, SafeTick, StreamingEstimator
from tipcast.safety import STATES, ConformalBound, Governor, Limits, calibrate, count_violations
from tipcast.safety.calibration import CALIBRATION_FORMAT, load_calibration
from tipcast.safety.evaluate import run_safety


@pytest.fixture(scope="module")
def fitted():
    """Damped velocity fitted on random walks, its bound calibrated on others, limits from all of them."""
    train = [random_stream(seed=s) for s in (1, 2, 3)]
    cal = [random_stream(seed=s) for s in (4, 5, 6)]
    scored = [random_stream(T=400, seed=s) for s in (10, 11)]
    est = cover(make_estimator("damped-velocity").fit(train), *train, *cal, *scored)
    bound = calibrate(ConformalBound(est.gain_, est.tau_), cal, est)
    limits = Limits.from_trials([s.trial for s in train + cal + scored])
    return est, bound, limits, scored


def live_run(est, safety, stream, seed=0, prepare: bool = False) -> list[SafeTick]:
    """The live loop on a shuffled, duplicated, late arrival schedule (as in test_streaming); with
    ``prepare`` the deferred work runs between ticks on two ticks in three, as a live loop would."""
    events = arrival_schedule(stream, np.random.default_rng(seed))
    receiver = Receiver(StreamingEstimator(est, capacity=64, safety=safety), insecure=True)
    out, i = [], 0
    for t in range(len(stream)):
        while i < len(events) and events[i][0] <= t:
            receiver.handle_datagram(encode(events[i][1], 0, stream.trial.frames[events[i][1]]))
            i += 1
        receiver.tick(stream.features[t])
        out.append(receiver.streaming.last)
        if prepare and t % 3:
            receiver.prepare()
    return out


def test_safe_tick_returns_estimate_radius_command_and_state(fitted) -> None:
    est, bound, limits, scored = fitted
    stream = scored[0]
    streaming = StreamingEstimator(est, safety=LiveSafety(bound, limits))
    assert streaming.safety.adaptive and streaming.safety.bound.gamma > 0  # online update on by default
    ticks = []
    for t in range(len(stream)):
        if stream.received[t]:
            streaming.offer(t, stream.trial.frames[t])
        ticks.append(streaming.safe_tick())
    first = int(np.argmax(stream.received))
    for t, x in enumerate(ticks):
        assert x.estimate.shape == (6,) and x.command.shape == (6,) and x.radius.shape == (2,)
        assert x.state.shape == (2,) and x.received == bool(stream.received[t])
        assert all(name in STATES for name in x.state_names)
        if t < first:  # nothing known yet: infinite radius, not driving the robot
            assert np.all(np.isinf(x.radius)) and x.state_names == ("waiting", "waiting")
        elif x.received:  # a classical estimator outputs the packet: radius 0, tracking or rejoining
            assert np.allclose(x.radius, 0.0) and set(x.state_names) <= {"tracking", "rejoining"}
        else:
            assert np.all(np.isfinite(x.radius) & (x.radius > 0))
            assert set(x.state_names) <= {"predicting", "holding"}
    assert np.array_equal(np.stack([x.estimate for x in ticks]), est.estimate(stream))
    assert not bound.theta.any()  # the caller's calibration is copied, never adapted in place
    with pytest.raises(ValueError, match="safe_tick needs"):
        StreamingEstimator(est).safe_tick()


@pytest.mark.parametrize("adaptive, prepare", [(True, False), (False, False), (True, True)])
def test_live_radius_and_command_equal_offline_run_safety(fitted, adaptive: bool, prepare: bool) -> None:
    """Bit for bit the offline numbers, whether or not the deferred shadow work runs between ticks."""
    est, bound, limits, scored = fitted
    for k, stream in enumerate(scored):
        live = live_run(est, LiveSafety(bound, limits, adaptive=adaptive), stream, seed=k, prepare=prepare)
        offline_bound = ConformalBound.from_dict({**bound.to_dict(), **({} if adaptive else {"gamma": 0.0})})
        off = run_safety(stream, est, offline_bound, Governor(limits))
        assert np.array_equal(np.stack([x.received for x in live]), stream.received)
        for name in ("estimate", "radius", "command", "state"):  # causal and the same numbers, bit for bit
            assert np.array_equal(np.stack([getattr(x, name) for x in live]), getattr(off, name)), name
    # the online update does move the radius (otherwise the switch would test nothing)
    on = live_run(est, LiveSafety(bound, limits), scored[1])
    off = live_run(est, LiveSafety(bound, limits, adaptive=False), scored[1])
    assert not np.array_equal(np.stack([x.radius for x in on]), np.stack([x.radius for x in off]))


@pytest.mark.parametrize("prepare", [False, True])
def test_live_own_feedback_equals_offline(fitted, prepare: bool) -> None:
    """The lost table of each received tick reaches the bound live (in ``prepare``, or
    before the estimator's next step when ``prepare`` was skipped) and the numbers are the offline ones."""
    _, bound, limits, scored = fitted
    train = [random_stream(seed=s) for s in (1, 2, 3)]
    est = cover(make_estimator("linear").fit(train), *train, *scored)
    own = ConformalBound.from_dict(bound.to_dict())
    for k, stream in enumerate(scored):
        live = live_run(est, LiveSafety(own, limits), stream, seed=k, prepare=prepare)
        off = run_safety(stream, est, ConformalBound.from_dict(own.to_dict()), Governor(limits))
        for name in ("estimate", "radius", "command", "state"):
            assert np.array_equal(np.stack([getattr(x, name) for x in live]), getattr(off, name)), name


def test_command_never_breaks_a_limit_on_an_adversarial_live_stream(fitted) -> None:
    """Teleports, far-out positions, NaN, duplicates and long outages: the command keeps every limit."""
    est, bound, limits, scored = fitted
    rng = np.random.default_rng(7)
    stream = scored[1]
    frames = stream.trial.frames.copy()
    T = len(frames)
    pos = frames[:, SCHEMA.psm_position]
    for t in rng.choice(T, 40, replace=False):  # jumps of up to 30 cm, in and out of the box
        pos[t] += rng.normal(0.0, 0.1, 6)
    pos[rng.choice(T, 5, replace=False)] = np.nan
    frames[:, SCHEMA.psm_position] = pos
    frames[rng.choice(T, 10, replace=False)[:, None], SCHEMA.psm_velocity] = 50.0  # absurd velocities
    received = rng.random(T) < 0.6
    received[150:230] = False  # a long outage: the bound grows past r_max, the governor holds
    streaming = StreamingEstimator(est, safety=LiveSafety(bound, limits, r_max=0.005))
    ticks = []
    for t in range(T):
        if received[t]:
            streaming.offer(t, frames[t])
            streaming.offer(t, frames[t])  # a duplicate is refused, never used twice
        if rng.random() < 0.2 and t + 3 < T:
            streaming.offer(t + 3, frames[t + 3] + 0.05)  # an early packet for a later tick (may be kept)
        ticks.append(streaming.safe_tick())
    cmd = np.stack([x.command for x in ticks])
    states = np.stack([x.state for x in ticks])
    driven = np.flatnonzero(states[:, 0] != 0)  # from the first packet on
    assert np.isfinite(cmd[driven]).all()
    assert count_violations(cmd[driven], limits) == 0
    assert sum(streaming.implausible.values()) > 0  # the gate did see the attack
    assert (states == STATES.index("holding")).any()  # and the long outage did hold


def test_calibrate_live_uses_user_c_and_reads_a_calibration_file(tmp_path) -> None:
    split = split_by_user(synthetic_task(seed=0, trials_per_user=1))
    est = make_estimator("damped-velocity").fit(fit_streams(split.train))
    bound, limits, source = calibrate_live(est, split)
    assert bound.calibrated and "user C" in source and np.isfinite(bound.quantiles).all()
    doc = {"format": CALIBRATION_FORMAT, "bound": bound.to_dict(), "limits": limits.to_dict()}
    (tmp_path / "calibration.json").write_text(json.dumps(doc))
    again, lim2, source2 = calibrate_live(est, split, checkpoint=str(tmp_path))
    assert source2.endswith("calibration.json") and again.to_dict() == bound.to_dict()
    assert lim2.to_dict() == limits.to_dict()
    (tmp_path / "calibration.json").write_text("{}")
    with pytest.raises(ValueError, match="not a usable calibration file"):
        load_calibration(tmp_path / "calibration.json")
