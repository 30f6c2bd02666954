"""The live path runs ``combined`` around a checkpoint's network by default (``bare``: the network alone), and
its safe output (estimate + radius + governor) live equals the same computed offline."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from tests.runtime.helpers import cover, random_stream
from tests.runtime.test_safe_live import live_run

from tipcast.estimators import make_estimator
from tipcast.estimators.combined import CombinedEstimator
from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics.splits import split_by_user
from tipcast.kinematics.synthetic import synthetic_task
from tipcast.protocol.streams import fit_streams
from tipcast.runtime.session import fit_estimator, offline_safety
from tipcast.runtime.streaming import LiveSafety
from tipcast.safety import ConformalBound, Limits, calibrate
from tipcast.safety.bounds import DEFAULT_SCALE_POWER, BoundConfig
from tipcast.safety.calibration import calibrate_bound
from tipcast.training.error_head import fit_checkpoint_head

torch.set_num_threads(1)


def test_the_demo_runs_combined_around_a_checkpoint_by_default(tiny_checkpoint: Path) -> None:
    split = split_by_user(synthetic_task(seed=0, trials_per_user=1))
    est = fit_estimator(None, str(tiny_checkpoint), split.train, val=split.val)
    assert isinstance(est, CombinedEstimator) and est.name == "combined"
    assert est.names_ == ("informer", "damped-velocity")
    bare = fit_estimator(None, str(tiny_checkpoint), split.train, val=split.val, bare=True)
    assert isinstance(bare, NeuralEstimator) and bare.name == "informer"


def test_combined_safe_output_live_equals_offline(tiny_checkpoint: Path) -> None:
    train = [random_stream(seed=s) for s in (1, 2)]
    cal = [random_stream(seed=s) for s in (4, 5)]
    stream = random_stream(T=300, seed=12)
    ce = make_estimator("combined", neural=NeuralEstimator.from_checkpoint(tiny_checkpoint), k_max_s=20 / 30)
    ce = cover(ce.fit(train, weight_streams=[random_stream(seed=3)]), *train, *cal, stream)
    dv = make_estimator("damped-velocity").fit(train)
    # the combination's own errors
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_), cal, ce)
    limits = Limits.from_trials([s.trial for s in train + cal + [stream]])
    ticks = live_run(ce, LiveSafety(bound, limits), stream, prepare=True)
    tables = ce.lost_tables(stream, bound.reference.horizon)
    offline = offline_safety(stream, ce.estimate(stream), LiveSafety(bound, limits), tables)
    np.testing.assert_allclose(np.stack([x.estimate for x in ticks]), offline.estimate, rtol=0, atol=1e-9)
    radius = np.stack([x.radius for x in ticks])
    finite = np.isfinite(offline.radius)
    assert finite[~stream.received].sum() > 20
    np.testing.assert_allclose(radius[finite], offline.radius[finite], rtol=0, atol=1e-12)
    # the float32 model's batch-1 (live) and batched (offline) forecasts differ by ~1e-9 m, which the
    # governor's rate limits carry on for a few ticks: 1e-6 m (a micrometre) here
    np.testing.assert_allclose(np.stack([x.command for x in ticks]), offline.command, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(np.stack([x.state for x in ticks]), offline.state)


def test_combined_with_an_error_head_live_equals_offline(tiny_checkpoint: Path, tmp_path: Path) -> None:
    """The bound scaled by the network's error head (the default once a checkpoint has one): live (the
    scales supplied by ``LiveSafety.settle`` / ``prepare``) equals offline (``lost_tables_and_scales``)."""
    train = [random_stream(seed=s) for s in (1, 2)]
    cal = [random_stream(seed=s) for s in (4, 5)]
    stream = random_stream(T=300, seed=12)
    shutil.copy(tiny_checkpoint / "best.pt", tmp_path / "best.pt")
    fit_checkpoint_head(tmp_path, [s.trial for s in train])
    neural = NeuralEstimator.from_checkpoint(tmp_path)
    ce = make_estimator("combined", neural=neural, k_max_s=20 / 30)
    ce = cover(ce.fit(train, weight_streams=[random_stream(seed=3)]), *train, *cal, stream)
    assert ce.error_head_steps == neural.feature_config.horizon
    dv = make_estimator("damped-velocity").fit(train)
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_, BoundConfig(scale_power=0.5,
                                                                 scale_horizon=ce.error_head_steps)), cal, ce)
    limits = Limits.from_trials([s.trial for s in train + cal + [stream]])
    for prepare in (True, False):
        ticks = live_run(ce, LiveSafety(bound, limits), stream, prepare=prepare)
        tables, scales = ce.lost_tables_and_scales(stream, bound.reference.horizon)
        offline = offline_safety(stream, ce.estimate(stream), LiveSafety(bound, limits), tables, scales)
        radius = np.stack([x.radius for x in ticks])
        finite = np.isfinite(offline.radius)
        assert finite[~stream.received].sum() > 20
        # the head's float32 output, batch 1 live and batched offline: equal to ~1e-7 relative
        np.testing.assert_allclose(radius[finite], offline.radius[finite], rtol=1e-5, atol=0)
    # without the head's scales the same bound is a clear error, live and offline
    with pytest.raises(ValueError, match="error scales"):
        offline_safety(stream, ce.estimate(stream), LiveSafety(bound, limits), tables)


def test_calibrate_bound_uses_the_error_head_when_the_estimator_has_one(tiny_checkpoint: Path,
                                                                        tmp_path: Path) -> None:
    split = split_by_user(synthetic_task(seed=0, trials_per_user=1))
    shutil.copy(tiny_checkpoint / "best.pt", tmp_path / "best.pt")
    fit_checkpoint_head(tmp_path, split.train)
    fit = fit_streams(split.train)
    neural = NeuralEstimator.from_checkpoint(tmp_path).fit(fit)
    bound = calibrate_bound(neural, split, seeds=(100,))
    assert bound.scaled and bound.scale_horizon == neural.feature_config.horizon
    assert bound.scale_power.tolist() == list(DEFAULT_SCALE_POWER)
    assert not calibrate_bound(make_estimator("damped-velocity").fit(fit), split, seeds=(100,)).scaled
