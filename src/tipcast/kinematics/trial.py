"""A kinematic trial: one recording of one user performing one task."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tipcast.kinematics.schema import FRAME_RATE_HZ, N_COLUMNS, SCHEMA


@dataclass(frozen=True)
class Trial:
    """One trial: ``frames`` is T x 76 (float64, metres / m/s), sampled at ``rate_hz`` (JIGSAWS: 30 Hz).

    ``user`` is the JIGSAWS user letter (B..I), ``skill`` the self-reported level (N/I/E) and
    ``grs`` the global rating score from the meta file (None for synthetic trials without one).
    """

    name: str
    task: str
    user: str
    frames: np.ndarray
    skill: str = ""
    grs: float | None = None
    rate_hz: float = FRAME_RATE_HZ
    source: str = field(default="", compare=False)  # file the trial came from ("" for synthetic)
    #: the 6 GRS items from the meta file (None when unknown, e.g. synthetic trials)
    grs_items: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.frames.ndim != 2 or self.frames.shape[1] != N_COLUMNS:
            raise ValueError(f"trial {self.name}: frames must be T x {N_COLUMNS}, got {self.frames.shape}")

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    @property
    def psm_position(self) -> np.ndarray:
        """T x 6 PSM tool-tip positions [left xyz, right xyz] in metres: the estimation target."""
        return self.frames[:, SCHEMA.psm_position]
