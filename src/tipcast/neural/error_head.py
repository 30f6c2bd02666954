"""The error head: a distributional output on a trained network, the error bound's second difficulty score.

At each forecast step h = 1..H the head reads the network's last hidden state (the input of its output
projection, d_model numbers) and gives log s(h) per arm: the scale of the forecast's 3-D error there, trained
with the Gaussian negative log-likelihood of that error (isotropic per arm: ‖e‖²/2s² + 3 log s). The bound
scales its radius by s^β on top of the shadow EWMA σ (``tipcast.safety.bounds``).

Why post hoc, on a frozen network: the forecasts stay exactly the trained checkpoint's, so nothing measured
about the estimates moves, and the head costs one small matrix product per forecast. Chosen on validation user
C (``experiments/bound_error_head``): the head alone is a worse score than
σ (wider on c1..c4 and the bursts), σ and the head together with β = 0.5 are narrower than σ alone at the same
coverage on 26 of 27 (seed, condition) cells.

``WithErrorHead(model, head)`` is the model the estimator then runs: ``[B, H, 6 + 2]``, the correction and
log s, from one forward pass; an export of it carries the head (one graph, parity tested).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from tipcast.neural.features import FeatureStats
from tipcast.neural.forecast import predict_source, split_output
from tipcast.neural.linear_stage import WithLinearStage
from tipcast.neural.prior import DampedPrior
from tipcast.neural.windows import INFERENCE_BATCH, WindowSource, build_source

#: extra output channels of a model with an error head: log s per arm
N_SCALE = 2
#: the unit of the head's log s (metres): in millimetres the outputs sit near 0, where float32 exports keep
#: them to ~1e-6 (log s in metres, near −7, lost an order of magnitude in the ONNX parity check)
SCALE_UNIT_M = 1e-3
#: how many Adam steps ``fit_error_head`` takes (the NLL on user-B..H forecasts is flat after ~200)
FIT_STEPS = 300


def hidden_tap(model: nn.Module) -> nn.Linear:
    """The output projection whose input is the hidden state the head reads; a clear error if none."""
    inner = model.net if isinstance(model, WithLinearStage) else model
    tap = getattr(inner, "projection", None)
    if not isinstance(tap, nn.Linear):
        raise ValueError(f"error head: {type(inner).__name__} has no output projection (nn.Linear "
                         "'projection') to read its hidden state from; only the Informer has one")
    return tap


class ErrorHead(nn.Module):
    """log (s / 1 mm) [B, H, 2] = W · hidden [B, H, d] + b_h: one linear map for every step plus a bias per
    step (``output_scales`` turns the output into metres)."""

    def __init__(self, d_model: int, horizon: int) -> None:
        super().__init__()
        self.lin = nn.Linear(d_model, N_SCALE)
        nn.init.zeros_(self.lin.weight)
        nn.init.zeros_(self.lin.bias)
        self.bias = nn.Parameter(torch.zeros(horizon, N_SCALE))  # 1 mm: a sane start

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        return self.lin(hidden) + self.bias

    def to_dict(self) -> dict[str, Any]:
        """What a checkpoint stores (tensors and ints only: it loads with ``weights_only=True``)."""
        return {"d_model": self.lin.in_features, "horizon": self.bias.shape[0],
                "state": {k: v.detach().clone() for k, v in self.state_dict().items()}}

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "checkpoint") -> ErrorHead:
        try:
            head = cls(int(d["d_model"]), int(d["horizon"]))
            head.load_state_dict(d["state"])
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise ValueError(f"{source}: unusable error head ({type(e).__name__}: {e})") from None
        return head


class WithErrorHead(nn.Module):
    """``model``'s forward with the head's log s appended: ``[B, H, 6 + 2]``."""

    def __init__(self, model: nn.Module, head: ErrorHead) -> None:
        super().__init__()
        self.model, self.head = model, head
        tap = hidden_tap(model)
        if tap.in_features != head.lin.in_features:
            raise ValueError(f"error head: it reads {head.lin.in_features} hidden numbers, the model's "
                             f"projection has {tap.in_features}")
        self._hidden: torch.Tensor | None = None
        tap.register_forward_pre_hook(self._grab)

    def _grab(self, _module: nn.Module, inputs: tuple[torch.Tensor, ...]) -> None:
        self._hidden = inputs[0]

    def forward(self, x_enc: torch.Tensor, x_dec: torch.Tensor, err_enc: torch.Tensor | None = None
                ) -> torch.Tensor:
        delta = self.model(x_enc, x_dec, err_enc)
        hidden, self._hidden = self._hidden, None
        assert hidden is not None, "the output projection did not run"
        return torch.cat([delta, self.head(hidden).to(delta.dtype)], dim=-1)


def output_scales(head_output: np.ndarray) -> np.ndarray:
    """s in metres from the head's output (log s in millimetres)."""
    return SCALE_UNIT_M * np.exp(head_output)


@torch.no_grad()
def hidden_and_errors(model: nn.Module, source: WindowSource, prior: DampedPrior, stats: FeatureStats,
                      batch_size: int = INFERENCE_BATCH, proj: Any = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every window of ``source``: the hidden state (N, H, d) float32, the forecast's 3-D error per arm
    (N, H, 2) metres, and which steps are inside the stream (N, H)."""
    feats: list[np.ndarray] = []
    hook = hidden_tap(model).register_forward_pre_hook(
        lambda _m, inp: feats.append(inp[0].float().numpy().copy()))
    try:
        fc, keep = predict_source(model, source, prior, stats, batch_size, proj=proj)
    finally:
        hook.remove()
    H = source.cfg.horizon
    valid = source.valid[source.anchors[:, None] + np.arange(1, H + 1)]
    err = np.linalg.norm((fc - keep["truth"]).reshape(*fc.shape[:2], 2, 3), axis=-1)
    hidden = np.concatenate(feats) if feats else np.zeros((0, H, hidden_tap(model).in_features), np.float32)
    return hidden, err, valid


def fit_error_head(hidden: np.ndarray, err: np.ndarray, valid: np.ndarray, steps: int = FIT_STEPS,
                   seed: int = 0, lr: float = 0.02) -> ErrorHead:
    """The head that minimises the Gaussian NLL of ``err`` (metres) given ``hidden`` (full-batch Adam,
    seeded)."""
    if not valid.any():
        raise ValueError("fit_error_head: no forecast step to fit on")
    g = torch.Generator().manual_seed(seed)
    head = ErrorHead(hidden.shape[-1], hidden.shape[1])
    with torch.no_grad():  # a random start (seeded) so the linear map is not stuck at zero by symmetry
        head.lin.weight.normal_(0.0, 1e-3, generator=g)
    h = torch.from_numpy(np.ascontiguousarray(hidden, dtype=np.float32))
    e2 = torch.from_numpy(((err / SCALE_UNIT_M) ** 2).astype(np.float32))
    m = torch.from_numpy(valid.astype(np.float32))[..., None]
    n = m.sum() * N_SCALE
    opt = torch.optim.Adam(head.parameters(), lr=lr)
    for _ in range(steps):
        log_s = head(h)
        loss = ((e2 * torch.exp(-2 * log_s) / 2 + 3 * log_s) * m).sum() / n
        opt.zero_grad()
        loss.backward()
        opt.step()
    return head.eval()


def gaussian_nll(head: ErrorHead, hidden: np.ndarray, err: np.ndarray, valid: np.ndarray) -> float:
    """Mean NLL per (step, arm) of ``err`` (metres) under ``head``, in millimetre units (for tests and
    reports)."""
    with torch.no_grad():
        log_s = head(torch.from_numpy(np.ascontiguousarray(hidden, dtype=np.float32))).double().numpy()
    nll = (err / SCALE_UNIT_M) ** 2 * np.exp(-2 * log_s) / 2 + 3 * log_s
    return float(nll[valid].mean())


def error_head_for(model: nn.Module, streams: Sequence, prior: DampedPrior, stats: FeatureStats,
                   cfg: Any, proj: Any = None, steps: int = FIT_STEPS, seed: int = 0) -> ErrorHead:
    """Fit a head for ``model`` on ``streams`` (the training users' streams): every forecast the estimator
    would use (anchors followed by a loss)."""
    src = build_source(list(streams), prior, stats, cfg, anchors="loss")
    return fit_error_head(*hidden_and_errors(model, src, prior, stats, proj=proj), steps=steps, seed=seed)


__all__ = ["FIT_STEPS", "N_SCALE", "SCALE_UNIT_M", "ErrorHead", "WithErrorHead", "error_head_for",
           "fit_error_head", "gaussian_nll", "hidden_and_errors", "hidden_tap", "output_scales",
           "split_output"]
