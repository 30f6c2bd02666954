"""The six classical estimators by name (no torch): what the registry lists and ``combined`` draws its
classical candidates from. Kept apart from ``registry`` so that ``combined`` (which the registry builds on
demand) and the registry each import this module and not each other."""

from __future__ import annotations

from tipcast.estimators.base import Estimator
from tipcast.estimators.extrapolation import (
    DampedVelocity,
    HoldLast,
    LinearExtrapolation,
    VelocityExtrapolation,
)
from tipcast.estimators.kalman import KalmanCA, KalmanCV

#: name -> class, in the order tables list them
CLASSICAL_ESTIMATORS: dict[str, type[Estimator]] = {
    cls.name: cls
    for cls in (HoldLast, LinearExtrapolation, VelocityExtrapolation, DampedVelocity, KalmanCV, KalmanCA)
}
