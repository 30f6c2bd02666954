"""The live path runs ``combined`` around a checkpoint's network by default (``bare``: the network alone), and
its safe output (estimate + radius + governor) live equals the same computed offline."""

from __future__ import annotations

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
from tipcast.runtime.session import fit_estimator, offline_safety
from tipcast.runtime.streaming import LiveSafety
from tipcast.safety import ConformalBound, Limits, calibrate

torch.set_num_threads(1)


def test_the_demo_runs_combined_around_a_checkpoint_by_default(tiny_checkpoint: Path) -> None:
    split = split_by_user(synthetic_task(seed=0, trials_per_user=1))
    est = fit_estimator(None, str(tiny_checkpoint), split.train, val=split.val)
    assert isinstance(est, CombinedEstimator) and est.name == "combined"
    assert est.names_ == ("informer", "damped-velocity")
    bare = fit_estimator(None, str(tiny_checkpoint), split.train, val=split.val, bare=True)
    assert isinstance(bare, NeuralEstimator) and bare.name == "informer"


@pytest.mark.parametrize("feedback", ["reference", "own"])
def test_combined_safe_output_live_equals_offline(tiny_checkpoint: Path, feedback: str) -> None:
    train = [random_stream(seed=s) for s in (1, 2)]
    cal = [random_stream(seed=s) for s in (4, 5)]
    stream = random_stream(T=300, seed=12)
    ce = make_estimator("combined", neural=NeuralEstimator.from_checkpoint(tiny_checkpoint), k_max=20)
    ce = cover(ce.fit(train, weight_streams=[random_stream(seed=3)]), *train, *cal, stream)
    dv = make_estimator("damped-velocity").fit(train)
    # the combination's own errors
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_, feedback=feedback), cal, ce)
    limits = Limits.from_trials([s.trial for s in train + cal + [stream]])
    ticks = live_run(ce, LiveSafety(bound, limits), stream, prepare=True)
    tables = ce.lost_tables(stream, bound.reference.horizon) if feedback == "own" else None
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
