"""The damped-velocity prior every neural forecast is a correction on (g and τ fitted on training streams)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tipcast.kinematics.schema import DT
from tipcast.network.stream import damped_basis


@dataclass(frozen=True)
class DampedPrior:
    """prior_k = p_s + g · v_s · Δt · τ · (1 − e^(−k/τ)), τ in frames (the damped-velocity estimator)."""

    gain: float = 1.0
    tau: float = 8.0

    def basis(self, k: np.ndarray) -> np.ndarray:
        """g · Δt · τ(1 − e^(−k/τ)) per k: multiply by v (m/s) to get the offset in metres."""
        return self.gain * DT * damped_basis(k, self.tau)

    def offsets(self, v: np.ndarray, horizon: int) -> np.ndarray:
        """(..., 6) velocities -> (..., horizon, 6) offsets for k = 1..horizon."""
        b = self.basis(np.arange(1, horizon + 1))
        return v[..., None, :] * b[:, None]

    def to_dict(self) -> dict[str, float]:
        return {"gain": float(self.gain), "tau": float(self.tau)}

    @classmethod
    def from_dict(cls, d: dict[str, float]) -> DampedPrior:
        return cls(gain=float(d["gain"]), tau=float(d["tau"]))
