"""``peek_lost`` of the neural estimator: the next lost tick's estimate from the pending forecast, without a
deep copy and without changing what the stream then produces."""

from __future__ import annotations

import copy

import numpy as np
import torch
from tests.estimators.test_neural import _estimator
from tests.training.helpers import random_stream

from tipcast.safety.shadow import peek_lost

torch.set_num_threads(1)


def test_neural_peek_lost_is_the_next_lost_step_and_changes_nothing():
    est, trials = _estimator("gru")
    s = random_stream(trials[0], np.random.default_rng(5), p_loss=0.4)
    est.reset()
    f, r = s.trial.frames, s.received
    calls = 0
    for t in range(len(s)):
        before = copy.deepcopy(est)
        peek = est.peek_lost()
        np.testing.assert_allclose(peek, copy.deepcopy(est).step(None, s.features[t]), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(peek_lost(est), peek)  # the safety helper uses the method
        frame = f[t] if r[t] else None
        np.testing.assert_array_equal(est.step(frame, s.features[t]), before.step(frame, s.features[t]))
        calls += 1
    assert calls == len(s) and (~r).sum() > 5
