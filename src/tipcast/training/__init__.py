"""One trainer for every neural estimator: training data, config, the linear stage's fit, the training loop.

What a *running* model needs (features, prior, registry, checkpoints, the forecast call) is in
``tipcast.neural``; this package only adds what it takes to make one.
"""

from tipcast.training.config import TrainConfig
from tipcast.training.trainer import TrainResult, train

__all__ = ["TrainConfig", "TrainResult", "train"]
