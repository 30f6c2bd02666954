"""The plausibility gate: learned in ``fit``, saved with the estimator, refuses what is absurd and nothing
genuine, and every estimator's output stays finite and inside the workspace box whatever arrives.

The property test drives every estimator (the six classical ones, a tiny neural checkpoint and its ONNX
export) with adversarial streams (absurd finite values, huge jumps, values just outside the box, long
bursts, replayed frames) tick by tick and as a whole stream: both must agree (live = offline) and stay
inside the box.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tipcast.estimators import ESTIMATORS, make_estimator
from tipcast.estimators.gate import FACTOR, MARGIN_M, REASONS, GateState, PlausibilityGate
from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import Trial, split_by_user, synthetic_task
from tipcast.kinematics.schema import ARMS, SCHEMA, column_bounds, field
from tipcast.network import transmit
from tipcast.network.stream import ReceivedStream
from tipcast.protocol.streams import fit_streams

torch.set_num_threads(1)
CHECKPOINT = Path(__file__).resolve().parents[1] / "data" / "checkpoints" / "informer"
POS = SCHEMA.psm_position
T = 80  # ticks of an adversarial stream


def _short(trials: list[Trial], n: int) -> list[Trial]:
    return [Trial(name=t.name, task=t.task, user=t.user, frames=t.frames[:n].copy()) for t in trials]


SPLIT = split_by_user(synthetic_task(seed=0, n_users=8, trials_per_user=1))
TRAIN = _short(SPLIT.train, 400)
BASE = _short(SPLIT.test, 400)[0]  # a test user's trial: the gate never saw it
GATE = PlausibilityGate.learn(TRAIN)


def _stream(trial: Trial, received: np.ndarray | None = None) -> ReceivedStream:
    received = np.ones(len(trial), bool) if received is None else received
    return ReceivedStream(trial=trial, received=received, features=np.zeros((len(trial), 3)))


# -- what it learns -----------------------------------------------------------------------------------------
def test_gate_is_the_training_extremes_widened() -> None:
    pos = np.concatenate([t.psm_position for t in TRAIN])
    np.testing.assert_allclose(GATE.low, pos.min(0) - MARGIN_M)
    np.testing.assert_allclose(GATE.high, pos.max(0) + MARGIN_M)
    step = max(np.abs(np.diff(t.psm_position, axis=0)).max() for t in TRAIN)
    assert GATE.step_per_frame == pytest.approx(FACTOR * step)
    for i, arm in enumerate(ARMS):
        speed = max(np.linalg.norm(t.frames[:, field(arm, "linear_velocity")], axis=1).max() for t in TRAIN)
        assert GATE.speed_limit[i] == pytest.approx(FACTOR * speed)
    with pytest.raises(ValueError, match="factor > 1"):
        PlausibilityGate.learn(TRAIN, factor=1.0)
    with pytest.raises(ValueError, match="no training trials"):
        PlausibilityGate.learn([])


def test_fit_learns_it_and_it_round_trips_as_a_plain_dict() -> None:
    streams = [transmit(t, "c3", 0) for t in TRAIN]
    est = make_estimator("damped-velocity").fit(streams)
    assert est.gate_ == GATE
    params = json.loads(json.dumps(est.fitted_params()))  # plain JSON values, as results.json saves them
    assert set(params) == {"gain", "tau", "gate"}
    restored = PlausibilityGate.from_dict(params["gate"])
    assert restored == GATE
    other = make_estimator("damped-velocity", gain=est.gain_, tau=est.tau_).fit(streams[:1])
    assert other.gate_ != GATE
    assert other.set_gate(restored).gate_ == GATE
    # a saved gate decides exactly as the learnt one
    frames = BASE.frames.copy()
    frames[5, POS[0]] = GATE.high[0] + 1e-4
    stream = _stream(Trial(name="x", task="t", user="E", frames=frames))
    np.testing.assert_array_equal(other.estimate(stream), est.estimate(stream))
    assert other.gate_counts == est.gate_counts == {"box": 1}


# -- what it refuses ----------------------------------------------------------------------------------------
def _codes(frame: np.ndarray) -> str | None:
    code = int(GATE.reasons(frame)[0])
    assert GATE.frame_code(frame) == code  # the live path's one-frame check (fast path included) agrees
    return REASONS[code - 1] if code else None


def test_each_check_refuses_what_it_must_and_nothing_else() -> None:
    ok = BASE.frames[10].copy()
    assert _codes(ok) is None
    bounds = column_bounds()
    for col in (0, 20, 45, 75):  # master position, master rotation, PSM rotation, gripper
        for value in (1e308, -1e6, bounds[col] * 1.001):
            bad = ok.copy()
            bad[col] = value
            assert _codes(bad) == "physical", (col, value)
    for j in range(6):
        for edge, d in ((GATE.high[j], 1e-4), (GATE.low[j], -1e-4)):
            bad = ok.copy()
            bad[POS[j]] = edge + d
            assert _codes(bad) == "box"
            bad[POS[j]] = edge - d  # just inside
            assert _codes(bad) is None
    for i, arm in enumerate(ARMS):
        bad = ok.copy()
        bad[field(arm, "linear_velocity")] = GATE.speed_limit[i] * 1.01 / np.sqrt(3)
        assert _codes(bad) == "speed", arm
    assert _codes(np.full(76, np.nan)) == "physical"


def test_step_limit_scales_with_the_frames_since_the_last_accepted_packet() -> None:
    state = GateState(GATE)
    a = BASE.frames[0].copy()
    assert state.admit(a) is None
    jump = a.copy()
    jump[POS[0]] += 2.5 * GATE.step_per_frame  # too far for 1 or 2 frames, fine after 3
    assert state.admit(jump) == "step"
    assert state.admit(None) is None  # a lost tick
    assert state.admit(jump) is None  # 3 frames after the anchor: 2.5 x the limit is plausible
    assert state.counts == {"step": 1}
    # recovery from a forged anchor: a genuine frame is accepted once the limit covers the distance
    state.reset()
    far = a.copy()
    far[POS] = GATE.high - 1e-4  # a corner of the box, accepted as the first frame
    assert state.admit(far) is None
    k = 1
    while state.admit(a) == "step":
        k += 1
    assert k == int(np.ceil(np.abs(a[POS] - far[POS]).max() / GATE.step_per_frame))


def test_offline_admit_equals_the_tick_by_tick_gate() -> None:
    rng = np.random.default_rng(0)
    for _ in range(30):
        frames = BASE.frames[:120].copy()
        received = rng.random(120) > 0.3
        for t in rng.choice(120, 12, replace=False):
            frames[t, POS] += rng.choice([-1, 1], 6) * rng.choice([0.002, 0.02, 0.2])
        state = GateState(GATE)
        live = np.array([state.admit(frames[t] if received[t] else None) is None and received[t]
                         for t in range(120)])
        admitted, counts = GATE.admit(frames, received)
        np.testing.assert_array_equal(admitted, live)
        assert counts == state.counts


@pytest.mark.parametrize("task", ["Knot_Tying", "Needle_Passing"])
def test_no_genuine_packet_of_any_user_is_refused(jigsaws_root: Path, task: str) -> None:
    """Real JIGSAWS: the gate learned from the training users' streams keeps every frame of every trial of
    every user (training, validation and test), whole and through the lossiest conditions."""
    from tipcast.kinematics import load_task

    trials = load_task(jigsaws_root, task)
    split = split_by_user(trials)
    gate = make_estimator("hold-last").fit(fit_streams(split.train, ["c1"])).gate_
    assert gate == PlausibilityGate.learn(split.train)
    for trial in trials:
        admitted, counts = gate.admit(trial.frames, np.ones(len(trial), bool))
        assert not counts and admitted.all(), (trial.name, counts)
        assert gate.clamp(trial.psm_position, trial.psm_position[0])[1] == 0  # truth is inside the box
    for trial in split.val + split.test:
        for condition in ("c6", "b3"):  # a k-frame gap may move k times the one-frame limit
            s = transmit(trial, condition, 0)
            admitted, counts = gate.admit(trial.frames, s.received)
            assert not counts and (admitted == s.received).all(), (trial.name, condition)


# -- every estimator, adversarial streams -------------------------------------------------------------------
def _fitted() -> dict[str, object]:
    streams = [transmit(t, c, 0) for t in TRAIN for c in ("c3", "b1")]
    out: dict[str, object] = {name: make_estimator(name).fit(streams) for name in ESTIMATORS}
    neural = NeuralEstimator.from_checkpoint(CHECKPOINT).fit(streams)
    out["neural"] = neural
    from tipcast.runtime.export import with_backend  # onnxruntime: only this test needs it

    out["neural[onnx]"] = with_backend(neural, "onnx")
    return out


@pytest.fixture(scope="module")
def fitted() -> dict[str, object]:
    return _fitted()


@st.composite
def adversarial(draw) -> ReceivedStream:
    frames = BASE.frames[:T].copy()
    received = np.ones(T, bool)
    for _ in range(draw(st.integers(1, 8))):
        t = draw(st.integers(0, T - 1))
        kind = draw(st.sampled_from(["absurd", "jump", "outside", "edge", "burst", "replay", "speed"]))
        if kind == "absurd":  # a finite absurd value in any column
            frames[t, draw(st.integers(0, 75))] = draw(st.sampled_from([1e308, -1e308, 1e6, -1e6, 11.0]))
        elif kind == "jump":  # plausible on its own, far from the previous frame
            frames[t, POS] += np.array(draw(st.lists(st.floats(-0.3, 0.3), min_size=6, max_size=6)))
        elif kind == "outside":  # just outside the box
            j = draw(st.integers(0, 5))
            frames[t, POS[j]] = GATE.high[j] + 1e-6 if draw(st.booleans()) else GATE.low[j] - 1e-6
        elif kind == "edge":  # just inside, at a corner: the largest in-box jump
            frames[t, POS] = np.where(np.array(draw(st.lists(st.booleans(), min_size=6, max_size=6))),
                                      GATE.high - 1e-9, GATE.low + 1e-9)
        elif kind == "burst":  # a long outage
            received[t:t + draw(st.integers(5, 60))] = False
        elif kind == "replay":  # an older frame sent again as frame t
            frames[t] = frames[max(0, t - draw(st.integers(1, 40)))]
        else:  # a velocity column far beyond any training speed (but within the physical bound)
            frames[t, SCHEMA.psm_velocity[draw(st.integers(0, 5))]] = draw(st.sampled_from([5.0, -50.0]))
    return _stream(Trial(name="attack", task="t", user="E", frames=frames), received)


def _live(est, stream: ReceivedStream) -> np.ndarray:
    est.reset()
    frames, received = stream.trial.frames, stream.received
    return np.array([est.step(frames[t] if received[t] else None, stream.features[t])
                     for t in range(len(stream))])


def test_every_estimator_stays_finite_and_inside_the_box_whatever_arrives(fitted) -> None:
    seen = {"examples": 0, "refused": 0}

    @settings(max_examples=25, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
    @given(adversarial())
    def run(stream: ReceivedStream) -> None:
        for name, est in fitted.items():
            live = _live(est, stream)
            live_counts = est.gate_counts.copy()
            offline = est.estimate(stream)
            for out in (live, offline):
                assert np.isfinite(out).all(), name
                assert ((out >= GATE.low) & (out <= GATE.high)).all(), name
            tol = 1e-6 if name.startswith("neural") else 1e-12  # float32 model, batched vs one at a time
            np.testing.assert_allclose(live, offline, rtol=0, atol=tol, err_msg=name)
            assert est.gate_counts == live_counts, name  # the same frames refused, the same clamps
        seen["examples"] += 1
        seen["refused"] += sum(v for k, v in live_counts.items() if k != "clamped")

    run()
    assert seen["examples"] == 25 and seen["refused"] >= 10  # the attacks did reach the gate


def test_kalman_ca_never_goes_nan_after_an_absurd_packet(fitted) -> None:
    est = fitted["kalman-ca"]
    for value in (1e308, 1e6, -1e6, 5.0):
        frames = BASE.frames[:200].copy()
        frames[50, POS] = value
        out = _live(est, _stream(Trial(name="x", task="t", user="E", frames=frames)))
        assert np.isfinite(out).all() and est.gate_counts["physical" if abs(value) > 10 else "box"] == 1
        clean = _live(est, _stream(Trial(name="y", task="t", user="E", frames=BASE.frames[:200])))
        # the absurd packet is treated as lost: the filter only predicted through tick 50, then recovered
        assert np.abs(out - clean)[60:].max() < 1e-3


def test_an_extrapolation_that_runs_out_of_the_workspace_is_clipped_to_the_box(fitted) -> None:
    """A 200-tick outage after a fast move: velocity and linear extrapolation leave the box; the output
    is the box-clipped extrapolation, tick by tick and offline alike, and the clipped ticks are counted."""
    frames = BASE.frames[:260].copy()
    v = np.full(6, 0.03)  # m/s, towards the upper corner: 6 cm in the 60 received ticks, inside the box
    frames[:, POS] = GATE.low + 0.06 + np.arange(260)[:, None] * v / 30
    frames[:, SCHEMA.psm_velocity] = v
    received = np.arange(260) < 60
    stream = _stream(Trial(name="run", task="t", user="E", frames=frames), received)
    for name in ("linear", "velocity", "kalman-cv", "kalman-ca"):
        est = fitted[name]
        raw = est._estimate(stream)  # the estimator's own numbers, before the gate's clip
        assert (raw > GATE.high).any(), name  # the extrapolation does leave the workspace
        offline = est.estimate(stream)
        assert "box" not in est.gate_counts  # every received frame was inside: only the output is clipped
        np.testing.assert_array_equal(offline, np.clip(raw, GATE.low, GATE.high))
        outside = ((raw < GATE.low) | (raw > GATE.high)).any(axis=1)
        assert est.gate_counts == {"clamped": int(outside.sum())}
        np.testing.assert_allclose(_live(est, stream), offline, rtol=0, atol=1e-12)
        assert est.gate_counts == {"clamped": int(outside.sum())}


def test_a_non_finite_output_becomes_the_clipped_training_mean() -> None:
    from tipcast.estimators.base import Estimator

    class Broken(Estimator):
        name = "broken"

        def _reset(self) -> None:
            self._t = 0

        def _step(self, frame, features):
            self._t += 1
            return np.array([np.nan, np.inf, -np.inf, 1e308, 0.05, -1e-3]) if self._t % 2 else frame[POS]

    est = Broken().fit([_stream(t) for t in TRAIN])
    out = np.array([est.step(BASE.frames[t]) for t in range(4)])
    fallback = np.clip(est.mean_position_, GATE.low, GATE.high)
    np.testing.assert_array_equal(out[0, :3], fallback[:3])  # a non-finite row: the mean, all of it
    np.testing.assert_array_equal(out[1], BASE.frames[1, POS])
    assert np.isfinite(out).all() and ((out >= GATE.low) & (out <= GATE.high)).all()
    assert est.gate_counts == {"clamped": 2}
