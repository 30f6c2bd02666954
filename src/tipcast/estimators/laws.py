"""The extrapolation laws, each written once: what an estimator outputs k ticks after its last packet.

With p, v the last received PSM position and linear velocity (m/s) and k >= 0 ticks since:

- hold:      p
- linear:    p + k · slope                       (slope: metres per tick between the last two packets)
- velocity:  p + c(k) · v, c(k) = g · Δt · k
- damped:    p + c(k) · v, c(k) = g · Δt · τ(1 − e^(−k/τ))  (``network.stream.damped_basis``)
- Kalman:    row 0 of x_k, x_{k+1} = F · x_k     (x_0: the filter's posterior state at the last packet)

The estimators' per-tick ``step``, their batched ``estimate`` and ``lost_table``, ``combined``'s shadow
tables and the bound's damped-velocity reference (``tipcast.safety.shadow``, ``safety.conformal``) all call
these, so they cannot drift apart; each law is a handful of numpy operations whose float order is the one
every path shares (the committed results depend on it: ``experiments/results_unchanged``). The neural
models' prior (``tipcast.neural.prior.DampedPrior``, a lower layer) calls the same ``damped_basis``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from tipcast.kinematics.schema import DT
from tipcast.network.stream import damped_basis

#: the per-tick path reads c(k) for k < TABLE_TICKS (17 s at 30 Hz) from a table computed once per law: one
#: lookup instead of seven small numpy calls per tick (the same elementwise floats as ``coef``: tested)
TABLE_TICKS = 512


@dataclass(frozen=True)
class VelocityLaw:
    """p + c(k) · v with c(k) = g · Δt · b(k): b(k) = k (``tau`` None, velocity) or τ(1 − e^(−k/τ))."""

    gain: float
    tau: float | None = None

    def coef(self, k: np.ndarray | int) -> np.ndarray:
        """c(k) (seconds: multiply by v in m/s), elementwise on any shape of k."""
        k = np.asarray(k)
        basis = k.astype(float) if self.tau is None else damped_basis(k, self.tau)
        return self.gain * DT * basis

    @cached_property
    def _table(self) -> np.ndarray:
        return self.coef(np.arange(TABLE_TICKS))

    def at(self, p: np.ndarray, v: np.ndarray, k: int) -> np.ndarray:
        """The (6,) forecast k ticks after the anchor (p, v): the per-tick path."""
        c = self._table[k] if k < TABLE_TICKS else float(self.coef(np.array(k)))
        return p + c * v

    def table(self, p: np.ndarray, v: np.ndarray, k: np.ndarray) -> np.ndarray:
        """(..., len(k), 6) forecasts at ticks ``k`` after anchors p, v of shape (..., 6)."""
        return drift(p, v, self.coef(k))


def drift(p: np.ndarray, v: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """(..., len(coef), 6): p + c · v for each c of ``coef`` (``VelocityLaw.coef``, precomputed where many
    anchors share it) and anchors p, v of shape (..., 6)."""
    return p[..., None, :] + coef[:, None] * v[..., None, :]


def linear_at(p: np.ndarray, slope: np.ndarray, k: int | np.ndarray) -> np.ndarray:
    """p + k · slope (k ticks since the anchor; an array k of shape (n, 1) for n anchors at once)."""
    return p + slope * k


def linear_table(p: np.ndarray, slope: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(..., len(k), 6): ``linear_at`` at ticks ``k`` for anchors p, slope of shape (..., 6)."""
    return linear_at(p[..., None, :], slope[..., None, :], np.asarray(k)[:, None])


def kalman_ahead(F: np.ndarray, x: np.ndarray, horizon: int) -> np.ndarray:
    """(..., horizon, 6): row 0 of F^k · x for k = 1..horizon, x of shape (..., n, 6) (one predict a step:
    the float order of a filter run through lost ticks)."""
    out = np.empty((*x.shape[:-2], horizon, x.shape[-1]))
    for i in range(horizon):
        x = F @ x
        out[..., i, :] = x[..., 0, :]
    return out
