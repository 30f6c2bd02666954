"""Export parity (TorchScript, ONNX) vs the PyTorch model, the exported estimator keeps every field (the
constraint projection included), and the streaming estimator on ONNX Runtime."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from tests.runtime.helpers import cover, random_stream
from tests.runtime.test_streaming import run_streaming

from tipcast.estimators.combined import CombinedEstimator
from tipcast.estimators.gate import PlausibilityGate
from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import Trial, synthetic_task
from tipcast.network import transmit
from tipcast.runtime.export import export_checkpoint, load_neural_estimator, parity, with_backend

# trained with the constraint projection (tests/data/make_checkpoints.py); it moves estimates by ~0.3 mm
PROJECTED = Path(__file__).resolve().parents[1] / "data" / "checkpoints" / "gru_projection"


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_export_matches_pytorch(tiny_checkpoint: Path, tmp_path: Path, fmt: str) -> None:
    torch.set_num_threads(1)
    report = export_checkpoint(tiny_checkpoint, fmt, tmp_path / f"m.{fmt}")
    assert Path(report["out"]).is_file() and report["bytes"] > 0
    assert report["max_abs_diff"] <= 1e-5
    # and the check can fail: a perturbed model is far from the export
    est = NeuralEstimator.from_checkpoint(tiny_checkpoint)
    with torch.no_grad():
        next(est.model.parameters()).add_(0.1)
    from tipcast.runtime.export import load_backend

    assert parity(est.model, load_backend(fmt, report["out"]), est.feature_config) > 1e-3


def test_streaming_on_onnx_runtime_equals_offline_eager(tiny_checkpoint: Path) -> None:
    """Live path (one ORT forward per received packet, shuffled arrivals + duplicates) vs batched eager."""
    torch.set_num_threads(1)
    stream = random_stream(T=160, seed=21)
    eager = NeuralEstimator.from_checkpoint(tiny_checkpoint).fit([random_stream(seed=1)])
    offline = eager.estimate(stream)
    # the model must matter here, or the test proves nothing
    lost = ~stream.received
    prior_only = load_neural_estimator(tiny_checkpoint)
    with torch.no_grad():
        for p in prior_only.model.parameters():
            p.zero_()
    assert np.abs(prior_only.fit([random_stream(seed=1)]).estimate(stream)[lost] - offline[lost]).max() > 1e-4

    ort = load_neural_estimator(tiny_checkpoint, backend="onnx").fit([random_stream(seed=1)])
    online, receiver = run_streaming(ort, stream)
    np.testing.assert_allclose(online, offline, rtol=0, atol=1e-6)  # metres; float32 model, float64 rest
    assert receiver.stats.on_time == int(stream.received.sum())
    # the eager streaming path is the same to float precision
    online_eager, _ = run_streaming(eager, stream)
    np.testing.assert_allclose(online_eager, offline, rtol=0, atol=1e-9)


def test_prepare_between_ticks_changes_no_estimate_on_onnx_runtime(tiny_checkpoint: Path) -> None:
    """The live loop's prepare (forward off the critical path) gives bit-identical estimates to lazy ones."""
    torch.set_num_threads(1)
    stream = random_stream(T=160, seed=22)
    ort = load_neural_estimator(tiny_checkpoint, backend="onnx").fit([random_stream(seed=1)])
    # the random walk leaves the training walk's workspace box: a gate that covers it keeps every packet
    ort.set_gate(PlausibilityGate.learn([random_stream(seed=1).trial, stream.trial]))
    lazy, _ = run_streaming(ort, stream)
    lazy_forwards = ort.forwards
    prepared, _ = run_streaming(ort, stream, prepare=True)
    np.testing.assert_array_equal(prepared, lazy)
    assert ort.forwards == int(stream.received.sum()) > lazy_forwards  # one per received tick, in prepare


def test_latency_report_splits_estimate_from_tick_work(tiny_checkpoint: Path) -> None:
    """Per tick, estimate latency <= tick work, so every percentile is too; lost ticks are lookups."""
    from tipcast.runtime.latency import time_ticks

    torch.set_num_threads(1)
    est = load_neural_estimator(tiny_checkpoint).fit([random_stream(seed=1)])
    r = time_ticks(est, [random_stream(T=200, seed=s).trial for s in (3, 4)], ticks=300, warmup=20)
    assert set(r) == {"estimate_latency", "estimate_cpu", "tick_work"}
    for part in ("all", "received", "lost"):
        e, w = r["estimate_latency"][part], r["tick_work"][part]
        assert e["n"] == w["n"] > 0
        for q in ("p50_us", "p99_us", "max_us"):
            assert e[q] <= w[q]
    assert r["estimate_latency"]["all"]["n"] == 300


def _synthetic_stream(index: int, condition: str, seed: int):
    t = synthetic_task(seed=0, n_users=8, trials_per_user=1)[index]
    short = Trial(name=t.name, task=t.task, user=t.user, frames=t.frames[:250].copy())
    return transmit(short, condition, seed)


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_exported_estimator_keeps_the_projection_and_every_field(tmp_path: Path, fmt: str) -> None:
    torch.set_num_threads(1)
    stream = _synthetic_stream(2, "b1", seed=3)
    train = [_synthetic_stream(0, "c3", seed=1)]
    eager = NeuralEstimator.from_checkpoint(PROJECTED, beyond_horizon="prior", batch_size=3).fit(train)
    assert eager.projection is not None
    offline = eager.estimate(stream)
    # the projection is visible: without it the estimates move by far more than the tolerance below
    bare = NeuralEstimator.from_parts(dataclasses.replace(eager.network_, projection=None),
                                      eager.mean_position_, **eager.get_params())
    assert np.abs(bare.estimate(stream) - offline).max() > 1e-4  # metres

    exported = with_backend(eager, fmt)
    assert exported.model is not eager.model and exported.name == f"gru[{fmt}]"
    assert exported.projection == eager.projection
    # batch 3, "prior" kept (the network is the exported one: another model, the same everything else)
    assert {**exported.get_params(deep=False), "name": eager.name, "network": eager.network} == \
        eager.get_params(deep=False)
    np.testing.assert_array_equal(exported.mean_position_, eager.mean_position_)
    np.testing.assert_allclose(exported.estimate(stream), offline, rtol=0, atol=1e-6)
    online, _ = run_streaming(exported, stream)  # the live step path projects too
    np.testing.assert_allclose(online, offline, rtol=0, atol=1e-6)

    # the same through a file written by ``tipcast export`` (default parameters)
    path = tmp_path / f"m.{fmt}"
    export_checkpoint(PROJECTED, fmt, path)
    from_file = load_neural_estimator(PROJECTED, backend=fmt, model_file=path).fit(train)
    reference = NeuralEstimator.from_checkpoint(PROJECTED).fit(train)
    assert from_file.projection == reference.projection and from_file.name == f"gru[{fmt}]"
    np.testing.assert_allclose(from_file.estimate(stream), reference.estimate(stream), rtol=0, atol=1e-6)


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_combined_on_an_exported_backend_equals_eager(tiny_checkpoint: Path, fmt: str) -> None:
    """``with_backend`` of the combination exports its neural candidate; offline and live (shuffled
    arrivals, prepare between ticks) equal the eager combination's estimates."""
    torch.set_num_threads(1)
    train = [random_stream(seed=s) for s in (1, 2)]
    stream = random_stream(T=200, seed=23)
    neural = NeuralEstimator.from_checkpoint(tiny_checkpoint)
    eager = CombinedEstimator(neural=neural, k_max_s=20 / 30).fit(train,
                                                                  weight_streams=[random_stream(seed=3)])
    cover(eager, *train, stream)
    offline = eager.estimate(stream)
    lost = ~stream.received
    bare = cover(neural.fit(train), *train, stream).estimate(stream)
    assert np.abs(offline[lost] - bare[lost]).max() > 1e-5  # the combination is not the bare model here
    exported = with_backend(eager, fmt)
    assert exported.names_ == (f"informer[{fmt}]", *eager.names_[1:])
    assert exported.candidates_[0].model is not eager.candidates_[0].model
    np.testing.assert_allclose(exported.estimate(stream), offline, rtol=0, atol=1e-6)
    online, _ = run_streaming(exported, stream, prepare=True)
    np.testing.assert_allclose(online, offline, rtol=0, atol=1e-6)
