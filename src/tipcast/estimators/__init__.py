"""Estimators behind one causal interface (fit / estimate / step)."""

from tipcast.estimators.base import N_TARGETS, Estimator, NotFittedError
from tipcast.estimators.extrapolation import (
    DampedVelocity,
    HoldLast,
    LinearExtrapolation,
    VelocityExtrapolation,
)
from tipcast.estimators.kalman import KalmanBank, KalmanCA, KalmanCV
from tipcast.estimators.registry import COMPOSITE, ESTIMATORS, NAMES, make_estimator

__all__ = [
    "COMPOSITE",
    "ESTIMATORS",
    "NAMES",
    "N_TARGETS",
    "DampedVelocity",
    "Estimator",
    "HoldLast",
    "KalmanBank",
    "KalmanCA",
    "KalmanCV",
    "LinearExtrapolation",
    "NotFittedError",
    "VelocityExtrapolation",
    "make_estimator",
]
