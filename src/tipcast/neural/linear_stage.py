"""The closed-form linear stage's modules: a fixed linear map under a network (fitted by
``tipcast.training.linear_stage.fit_linear_stage``; see there for why and how).

The stage's weights are buffers, not parameters: the optimiser does not move them, they are saved in the
model's state dict and exported with it (ONNX/TorchScript see one matrix product).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from tipcast.neural.features import N_OUT


class LinearStage(nn.Module):
    """δ_lin = flatten(x_enc[:, -n_ticks:]) · W + b, reshaped to (B, H, 6); W, b are fitted buffers."""

    def __init__(self, n_ticks: int, c_in: int, horizon: int) -> None:
        super().__init__()
        if n_ticks < 1:
            raise ValueError(f"n_ticks must be >= 1, got {n_ticks}")
        self.n_ticks, self.horizon = n_ticks, horizon
        self.register_buffer("weight", torch.zeros(n_ticks * c_in, horizon * N_OUT))
        self.register_buffer("bias", torch.zeros(horizon * N_OUT))

    def forward(self, x_enc: torch.Tensor) -> torch.Tensor:
        x = x_enc[:, -self.n_ticks:, :].reshape(x_enc.shape[0], -1)
        return (x @ self.weight + self.bias).view(-1, self.horizon, N_OUT)

    def load_solution(self, weight: np.ndarray, bias: np.ndarray) -> None:
        """``weight`` (H, F, 6), ``bias`` (H, 6) as returned by :func:`fit_linear_stage`."""
        H = self.horizon
        self.weight.copy_(torch.from_numpy(np.transpose(weight, (1, 0, 2)).reshape(-1, H * N_OUT)))
        self.bias.copy_(torch.from_numpy(bias.reshape(H * N_OUT)))


class WithLinearStage(nn.Module):
    """``net(x_enc, x_dec, err_enc) + stage(x_enc)``: the network learns what the linear stage leaves."""

    def __init__(self, net: nn.Module, stage: LinearStage) -> None:
        super().__init__()
        self.net, self.stage = net, stage

    def forward(self, x_enc: torch.Tensor, x_dec: torch.Tensor, err_enc: torch.Tensor | None = None
                ) -> torch.Tensor:
        return self.net(x_enc, x_dec, err_enc) + self.stage(x_enc)
