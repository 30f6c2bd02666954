"""A closed-form linear stage under every neural model: ridge regression on the last few ticks' inputs.

Why: a least-squares map from the last N ticks' channels (positions relative to the anchor, velocities,
master arms, mask, ...) to the prior's residual at each horizon step k beats the damped-velocity prior by
~15 % on the short outages of c1..c4 (validation user C), while the networks trained by SGD on the same
inputs plateau at ~9 % (experiments/neural_models): the few-frame motion that predicts the next ticks
is small next to the window's spread, and gradient descent does not find it in the training budget.
Solving it in closed form first and training the network on what is left gives the network the easy part
for free; the network's output layer is zero-initialised, so an untrained model equals this stage.

Fit (``fit_linear_stage``): one normal-equation system per horizon step k over the training windows whose
step k is lost (the steps the forecast serves); the ridge strength λ_k is chosen per step from a grid on
the validation windows (user C), and a step where no λ beats "no correction" on validation gets none —
at long horizons the history says little and an overfitted map would hurt (b1..b3).

Options (``LinearStage``): far taps (explicit window positions instead of the last n ticks) and a gate on
the history — two maps, each fitted (and its λ chosen) on only the windows it serves (``gate=(G, clean)``:
those whose last G ticks all arrived, or the others), selected with the same test the graph runs
(``tipcast.neural.linear_stage.clean_history``).

The stage's weights are buffers, not parameters: the optimiser does not move them, they are saved in the
model's state dict and exported with it (ONNX/TorchScript see one matrix product).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from tipcast.neural.features import N_OUT, FeatureStats
from tipcast.neural.linear_stage import clean_history
from tipcast.neural.prior import DampedPrior
from tipcast.neural.windows import WindowSource

#: ridge strengths tried per horizon step, relative to the mean diagonal of XᵀX (scale-free)
RIDGE_GRID = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)


def design_matrix(batch: dict[str, np.ndarray], taps: int | Sequence[int]) -> np.ndarray:
    """Flattened encoder ticks + a constant: the last ``taps`` ticks, or the window positions ``taps``."""
    x = batch["x_enc"][:, -taps:, :] if isinstance(taps, int) else batch["x_enc"][:, list(taps), :]
    return np.concatenate([x.reshape(len(x), -1), np.ones((len(x), 1))], 1).astype(np.float64)


def fit_linear_stage(train_sources: Sequence[WindowSource], val_source: WindowSource, prior: DampedPrior,
                     stats: FeatureStats, n_ticks: int | Sequence[int], grid: Sequence[float] = RIDGE_GRID,
                     chunk: int = 4096, gate: tuple[int, bool] | None = None
                     ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Ridge fit per horizon step on ``train_sources``, λ per step chosen on ``val_source``.

    ``n_ticks``: the last n ticks of the window (what :class:`LinearStage` sees), or explicit window
    positions (``LinearStage.tap_positions`` with far taps). ``gate = (G, clean)``: fit on (and choose
    with) only the windows whose last G ticks all arrived (``clean`` True) or the others (False) — one of
    a gated stage's two maps. Returns ``weight`` (H, F, 6), ``bias`` (H, 6) in the trainer's normalised
    target units (F = ticks · c_in) and a report: the λ chosen per step (``None`` = no correction) and the
    validation MSE ratio to no correction per step.
    """
    if not train_sources:
        raise ValueError("fit_linear_stage needs at least one training source")
    xtx, xty = _normal_equations(train_sources, prior, stats, n_ticks, chunk, gate)
    H, F1 = xtx.shape[0], xtx.shape[1]
    vb = val_source.batch(np.arange(len(val_source)), prior, stats) if len(val_source) else None
    Xv = design_matrix(vb, n_ticks) if vb is not None else None
    keep = _gate_mask(vb, gate) if vb is not None else None
    sol = np.zeros((H, F1, N_OUT))
    chosen: list[float | None] = []
    ratio: list[float] = []
    for k in range(H):
        sel = vb["lost"][:, k] & keep if vb is not None else np.zeros(0, bool)
        best = None
        if sel.any() and xtx[k, -1, -1] > 0:  # windows to fit and to choose with
            best = _choose_ridge(xtx[k], xty[k], Xv[sel], vb["target"][sel, k], grid)
        if best is not None:
            sol[k] = best[2]
        chosen.append(best[0] if best is not None else None)
        ratio.append(best[1] if best is not None else 1.0)
    ticks = n_ticks if isinstance(n_ticks, int) else list(n_ticks)
    report = {"n_ticks": ticks, "lambda": chosen, "val_mse_ratio": ratio}
    if gate is not None:
        report["gate"] = {"ticks": gate[0], "clean": gate[1]}
    return sol[:, :-1], sol[:, -1], report


def _gate_mask(batch: dict[str, np.ndarray], gate: tuple[int, bool] | None) -> np.ndarray:
    """The windows of ``batch`` one map of a gated stage serves (all of them without a gate)."""
    if gate is None:
        return np.ones(len(batch["x_enc"]), bool)
    return clean_history(batch["x_enc"], gate[0]) == gate[1]


def _normal_equations(train_sources: Sequence[WindowSource], prior: DampedPrior, stats: FeatureStats,
                      n_ticks: int | Sequence[int], chunk: int, gate: tuple[int, bool] | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """XᵀX (H, F+1, F+1) and XᵀY (H, F+1, 6) per horizon step k, over the windows whose step k is lost
    (and that the gate, if any, gives to this map)."""
    H = train_sources[0].cfg.horizon
    xtx = xty = None
    for src in train_sources:
        for i in range(0, len(src), chunk):
            b = src.batch(np.arange(i, min(i + chunk, len(src))), prior, stats)
            X = design_matrix(b, n_ticks)
            keep = _gate_mask(b, gate)
            if xtx is None:
                F1 = X.shape[1]
                xtx, xty = np.zeros((H, F1, F1)), np.zeros((H, F1, N_OUT))
            for k in range(H):
                sel = b["lost"][:, k] & keep
                if sel.any():
                    Xs = X[sel]
                    xtx[k] += Xs.T @ Xs
                    xty[k] += Xs.T @ b["target"][sel, k]
    if xtx is None:
        raise ValueError("fit_linear_stage: the training sources hold no window")
    return xtx, xty


def _choose_ridge(xtx: np.ndarray, xty: np.ndarray, Xs: np.ndarray, Ys: np.ndarray, grid: Sequence[float]
                  ) -> tuple[float, float, np.ndarray] | None:
    """The λ of ``grid`` with the lowest validation MSE on (Xs, Ys), if any beats no correction:
    (λ, its MSE over the no-correction MSE, the solution), else None."""
    F1 = xtx.shape[0]
    diag = max(np.trace(xtx) / F1, 1e-12)
    base = float((Ys**2).mean())
    best = None
    for lam in grid:
        w = np.linalg.solve(xtx + lam * diag * np.eye(F1), xty)
        err = float(((Xs @ w - Ys) ** 2).mean())
        if err < (base if best is None else best[0]):
            best = (err, lam, w)
    return None if best is None else (best[1], best[0] / base, best[2])
