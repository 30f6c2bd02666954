"""How ``tests/data/checkpoints/`` was made: tiny models trained with the code at commit a3a1db1, before the
architecture change (``tipcast.neural``). They pin that checkpoints written by older code still load and
give *the same numbers*: ``expected.npz`` holds each one's estimates of a fixed synthetic stream, computed
by that older code. Kept for the record; it imports the old module paths, so it does not run on today's
code (that is the point: the files must stay as that code wrote them).

    python tests/data/make_checkpoints.py   # at commit a3a1db1
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import Trial, synthetic_task
from tipcast.network import transmit
from tipcast.training.config import TrainConfig
from tipcast.training.trainer import train

HERE = Path(__file__).parent / "checkpoints"
FEATURES = {"seq_len": 12, "label_len": 4, "horizon": 6}
RUNS = {
    # the default model family with the linear stage and master channels
    "informer": {"model": "informer", "model_params": {"d_model": 8, "n_heads": 2, "d_ff": 16}},
    # the constraint projection on: the export bug of issue 9 lost it
    "gru_projection": {"model": "gru", "model_params": {"d_model": 8}, "projection": True},
}


def trials() -> list[Trial]:
    ts = synthetic_task(seed=0, n_users=8, trials_per_user=1)
    return [Trial(name=t.name, task=t.task, user=t.user, frames=t.frames[:250].copy()) for t in ts[:3]]


def main() -> None:
    torch.set_num_threads(1)
    ts = trials()
    expected = {}
    for name, over in RUNS.items():
        cfg = TrainConfig.from_dict({"features": FEATURES, "max_steps": 6, "eval_every": 3, "batch_size": 16,
                                     "warmup_steps": 1, "train_conditions": ["c3", "b1"],
                                     "val_conditions": ["c3", "b1"], "num_threads": 1, "linear_traces": 1,
                                     **over})
        out = HERE / name
        train(cfg, ts[:2], ts[2:], out, resume=False, progress=False)
        (out / "last.pt").unlink()  # only best.pt is needed to load
        est = NeuralEstimator.from_checkpoint(out)
        stream = transmit(ts[2], "b1", seed=3)
        expected[name] = est.estimate(stream)
    np.savez(HERE / "expected.npz", **expected)


if __name__ == "__main__":
    main()
