"""tipcast.Pipeline: the patient side as one object — equal to the offline path, causal, gated, persistent."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import tipcast
from tipcast import Pipeline
from tipcast.kinematics import split_by_user, synthetic_task
from tipcast.network import transmit
from tipcast.runtime.packet import Packet
from tipcast.runtime.persist import PersistError
from tipcast.runtime.session import offline_safety
from tipcast.runtime.streaming import LiveSafety

CHECKPOINT = Path(__file__).resolve().parents[1] / "data" / "checkpoints" / "informer"


@pytest.fixture(scope="module")
def trials():
    return synthetic_task(seed=0)


@pytest.fixture(scope="module")
def pipe(trials) -> Pipeline:
    return Pipeline.for_estimator("damped-velocity", trials)


def _run(pipe: Pipeline, stream, n: int | None = None, extra=None) -> list:
    """Tick ``pipe`` through ``stream``: packet t offered before tick t when received (``extra(t)``: more
    packets offered before tick t)."""
    pipe.reset()
    frames, out = stream.trial.frames, []
    for t in range(n or len(stream)):
        for p in (extra(t) if extra else []):
            pipe.offer(p)
        if stream.received[t]:
            pipe.offer(Packet(t, round(t / 30 * 1e9), frames[t]))
        out.append(pipe.tick())
    return out


def test_public_names_resolve_and_import_tipcast_stays_light() -> None:
    assert sorted(tipcast.__all__) == sorted(tipcast._EXPORTS)
    for name in tipcast.__all__:
        assert getattr(tipcast, name) is not None
    code = "import sys, tipcast; tipcast.Pipeline; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_ticks_equal_the_offline_estimate_bound_and_command(pipe, trials) -> None:
    stream = transmit(split_by_user(trials).test[0], "c3", 0)
    ticks = _run(pipe, stream)
    est = pipe.estimator
    offline = est.estimate(stream)
    np.testing.assert_array_equal(np.stack([k.estimate for k in ticks]), offline)
    # the same bound and governor stepped offline over the offline estimates (a fresh copy of the calibration)
    ref = offline_safety(stream, offline, LiveSafety(pipe.bound, pipe.limits),
                         est.lost_tables(stream, pipe.bound.reference.horizon))
    np.testing.assert_allclose(np.stack([k.radius for k in ticks])[1:], ref.radius[1:], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(np.stack([k.command for k in ticks]), ref.command)
    assert [k.received for k in ticks] == list(stream.received)
    assert ticks[10].t == pytest.approx(10 / 30)
    lost = ~stream.received
    err = np.linalg.norm((offline - stream.truth).reshape(-1, 2, 3), axis=-1)
    coverage = (err[lost] <= np.stack([k.radius for k in ticks])[lost]).mean()
    assert 0.85 < coverage <= 1.0  # one trace of one trial: near the nominal 95 %, not a calibration check


def test_a_future_packet_changes_nothing_before_its_tick(pipe, trials) -> None:
    stream = transmit(split_by_user(trials).test[0], "b2", 1)
    frames = stream.trial.frames
    plain = _run(pipe, stream, 120)
    # every packet also offered 7 ticks early (the buffer keeps it for its own tick)
    early = _run(pipe, stream, 120, extra=lambda t: [Packet(t + 7, 0, frames[t + 7])] if stream.received[
        t + 7] else [])
    for a, b in zip(plain, early, strict=True):
        np.testing.assert_array_equal(a.command, b.command)


def test_absurd_packet_is_dropped_and_counted_not_estimated_from(pipe, trials) -> None:
    trial = split_by_user(trials).test[0]
    pipe.reset()
    pipe.offer(Packet(0, 0, trial.frames[0]))
    first = pipe.tick()
    bad = trial.frames[1].copy()
    bad[38:41] = 40.0  # a left PSM position 40 m away
    assert pipe.offer(Packet(1, 0, bad)) == "implausible"
    second = pipe.tick()
    assert not second.received and second.state[0] in ("predicting", "holding")
    assert np.abs(second.estimate - first.estimate).max() < 0.01
    assert pipe.stats["rejected_by_reason"] == {"implausible": 1}


def test_estimator_without_gate_or_fit_is_refused(pipe, trials) -> None:
    from tipcast import make_estimator

    with pytest.raises(ValueError, match="not fitted"):
        Pipeline(make_estimator("hold-last"), pipe.bound, pipe.limits)
    bare = make_estimator("hold-last").fit([transmit(trials[0], "c1", 0)]).set_gate(None)
    with pytest.raises(ValueError, match="plausibility gate"):
        Pipeline(bare, pipe.bound, pipe.limits)


def test_save_load_gives_the_same_ticks_and_keeps_the_online_state(pipe, trials, tmp_path) -> None:
    stream = transmit(split_by_user(trials).test[1], "c5", 2)
    _run(pipe, stream)  # moves θ
    pipe.save(tmp_path)
    loaded = Pipeline.load(tmp_path)
    np.testing.assert_array_equal(loaded.bound.theta, pipe.bound.theta)
    assert loaded.estimator.get_params() == pipe.estimator.get_params()
    a, b = _run(pipe, stream, 300), _run(loaded, stream, 300)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.command, y.command)
        np.testing.assert_array_equal(x.radius, y.radius)


def test_a_broken_pipeline_file_is_one_clear_error(tmp_path) -> None:
    (tmp_path / "pipeline.json").write_text('{"format": "tipcast-pipeline-v1", "estimator": {}}')
    with pytest.raises(PersistError, match="pipeline.json"):
        Pipeline.load(tmp_path)
    (tmp_path / "pipeline.json").write_text("not json")
    with pytest.raises(PersistError, match="not a readable pipeline file"):
        Pipeline.load(tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("combined", [False, True])
def test_from_checkpoint_is_gated_and_saves_with_its_network(trials, tmp_path, combined) -> None:
    pipe = Pipeline.from_checkpoint(CHECKPOINT, trials, combined=combined)
    assert "gate_" in vars(pipe.estimator)
    assert pipe.estimator.name == ("combined" if combined else "informer")
    pipe.save(tmp_path)
    assert (tmp_path / "model.pt").is_file()
    loaded = Pipeline.from_checkpoint(tmp_path, combined=combined)  # its pipeline.json: no data needed
    stream = transmit(split_by_user(trials).test[0], "c3", 0)
    for x, y in zip(_run(pipe, stream, 150), _run(loaded, stream, 150), strict=True):
        np.testing.assert_array_equal(x.command, y.command)
    bad = stream.trial.frames[0].copy()
    bad[57:60] = 1e6
    assert loaded.offer(Packet(150, 0, bad)) == "implausible"
