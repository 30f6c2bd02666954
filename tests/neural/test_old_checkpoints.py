"""Checkpoints written by older code load and give the numbers that code gave (``tests/data/checkpoints``,
made at commit a3a1db1 by ``tests/data/make_checkpoints.py``, before ``tipcast.neural`` existed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import Trial, synthetic_task
from tipcast.network import transmit

DATA = Path(__file__).resolve().parents[1] / "data" / "checkpoints"
torch.set_num_threads(1)


def _stream():
    # the stream make_checkpoints.py scored: the third short synthetic trial under b1, trace seed 3
    t = synthetic_task(seed=0, n_users=8, trials_per_user=1)[2]
    return transmit(Trial(name=t.name, task=t.task, user=t.user, frames=t.frames[:250].copy()), "b1", seed=3)


@pytest.mark.parametrize("name", ["informer", "gru_projection"])
def test_old_checkpoint_gives_the_stored_estimates(name: str) -> None:
    expected = np.load(DATA / "expected.npz")[name]
    est = NeuralEstimator.from_checkpoint(DATA / name)
    stream = _stream()
    assert (~stream.received).sum() > 0
    np.testing.assert_allclose(est.estimate(stream), expected, rtol=0, atol=1e-9)
