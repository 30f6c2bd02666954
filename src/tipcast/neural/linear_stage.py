"""The closed-form linear stage's modules: a fixed linear map under a network (fitted by
``tipcast.training.linear_stage.fit_linear_stage``; see there for why and how).

The stage's weights are buffers, not parameters: the optimiser does not move them, they are saved in the
model's state dict and exported with it (ONNX/TorchScript see one matrix product, or two and a select).

Two options (model parameters ``linear_far`` and ``linear_gate``, both off by default, see
experiments/long_bursts for what they were measured to do):

- far taps: besides the last ``n_ticks`` ticks the map also sees the ticks ``far`` lags before the anchor
  (a longer window's mean-reversion signal, for a longer horizon);
- a gate on the history: two maps, one for windows whose last ``gate`` ticks all arrived ("clean"), one
  for the rest. Under bursty loss the same few-tick motion means something else when the history has
  holes in it, and the networks on top were not seen to learn that interaction. The gate is computed from
  the mask channel of the window itself (causal: ticks up to the anchor only), the same way in training
  (:func:`clean_history`) and in the graph.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from tipcast.neural.features import MASK, N_OUT


def clean_history(x_enc: np.ndarray, ticks: int) -> np.ndarray:
    """(N,) bool: the last ``ticks`` ticks of each window (N, L, c_in) all arrived (what the gate reads)."""
    return x_enc[:, -ticks:, MASK].min(axis=1) > 0.5


def stage_taps(n_ticks: int, seq_len: int, far: Sequence[int] = ()) -> list[int]:
    """Window positions the stage reads: the last ``n_ticks`` ticks, then the ticks ``far`` lags before the
    anchor (position L - 1 - lag); the layout of ``fit_linear_stage``'s design matrix."""
    near = list(range(seq_len - n_ticks, seq_len))
    bad = [j for j in far if not n_ticks <= j < seq_len]
    if bad:
        raise ValueError(f"linear_far: lags must lie in [{n_ticks}, {seq_len - 1}] (beyond the last "
                         f"{n_ticks} ticks, inside the {seq_len}-tick window), got {bad}")
    if len(set(far)) != len(far):
        raise ValueError(f"linear_far: repeated lag in {list(far)}")
    return near + [seq_len - 1 - j for j in far]


class LinearStage(nn.Module):
    """δ_lin = flatten(x_enc[:, taps]) · W + b, reshaped to (B, H, 6); W, b are fitted buffers.

    ``far`` (lags) adds taps beyond the last ``n_ticks`` (needs ``seq_len``); ``gate`` > 0 adds a second
    map (``weight_clean``, ``bias_clean``) used where the last ``gate`` ticks all arrived."""

    def __init__(self, n_ticks: int, c_in: int, horizon: int, far: Sequence[int] = (), gate: int = 0,
                 seq_len: int | None = None) -> None:
        super().__init__()
        if n_ticks < 1:
            raise ValueError(f"n_ticks must be >= 1, got {n_ticks}")
        if gate < 0:
            raise ValueError(f"gate must be >= 0, got {gate}")
        if far and seq_len is None:
            raise ValueError("LinearStage: far taps need the window length seq_len")
        if gate and seq_len is not None and gate > seq_len:
            raise ValueError(f"linear_gate={gate} is longer than the {seq_len}-tick window")
        self.n_ticks, self.horizon, self.gate = n_ticks, horizon, gate
        self.far = tuple(int(j) for j in far)
        taps = stage_taps(n_ticks, seq_len, self.far) if self.far else []
        self.n_taps = len(taps) or n_ticks
        # positions as a buffer (not saved: the parameters rebuild it), so the graph holds one gather
        self.register_buffer("taps", torch.tensor(taps, dtype=torch.long), persistent=False)
        F = self.n_taps * c_in
        self.register_buffer("weight", torch.zeros(F, horizon * N_OUT))
        self.register_buffer("bias", torch.zeros(horizon * N_OUT))
        if gate:
            self.register_buffer("weight_clean", torch.zeros(F, horizon * N_OUT))
            self.register_buffer("bias_clean", torch.zeros(horizon * N_OUT))

    @property
    def tap_positions(self) -> int | list[int]:
        """What ``fit_linear_stage`` takes as ``n_ticks``: the tick count, or the explicit positions."""
        return self.taps.tolist() if self.far else self.n_ticks

    def forward(self, x_enc: torch.Tensor) -> torch.Tensor:
        x = x_enc.index_select(1, self.taps) if self.far else x_enc[:, -self.n_ticks:, :]
        x = x.reshape(x_enc.shape[0], -1)
        out = x @ self.weight + self.bias
        if self.gate:
            clean = x_enc[:, -self.gate:, MASK].min(dim=1).values > 0.5
            out = torch.where(clean[:, None], x @ self.weight_clean + self.bias_clean, out)
        return out.view(-1, self.horizon, N_OUT)

    def load_solution(self, weight: np.ndarray, bias: np.ndarray,
                      clean: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """``weight`` (H, F, 6), ``bias`` (H, 6) as returned by :func:`fit_linear_stage`; ``clean`` the
        same for the clean-history map (required with a gate, refused without one)."""
        if (clean is None) != (not self.gate):
            raise ValueError("LinearStage.load_solution: a gated stage needs the clean map, an ungated one "
                             "takes none")
        H = self.horizon
        self.weight.copy_(torch.from_numpy(np.transpose(weight, (1, 0, 2)).reshape(-1, H * N_OUT)))
        self.bias.copy_(torch.from_numpy(bias.reshape(H * N_OUT)))
        if clean is not None:
            wc, bc = clean
            self.weight_clean.copy_(torch.from_numpy(np.transpose(wc, (1, 0, 2)).reshape(-1, H * N_OUT)))
            self.bias_clean.copy_(torch.from_numpy(bc.reshape(H * N_OUT)))


class WithLinearStage(nn.Module):
    """``net(x_enc, x_dec, err_enc) + stage(x_enc)``: the network learns what the linear stage leaves."""

    def __init__(self, net: nn.Module, stage: LinearStage) -> None:
        super().__init__()
        self.net, self.stage = net, stage

    def forward(self, x_enc: torch.Tensor, x_dec: torch.Tensor, err_enc: torch.Tensor | None = None
                ) -> torch.Tensor:
        return self.net(x_enc, x_dec, err_enc) + self.stage(x_enc)
