"""Estimators by name: what the CLI's ``--estimators`` and the benchmark grid refer to."""

from __future__ import annotations

from tipcast.estimators.base import Estimator
from tipcast.estimators.classical import CLASSICAL_ESTIMATORS

#: name -> class, in the order tables list them (the classical estimators, ``tipcast.estimators.classical``)
ESTIMATORS: dict[str, type[Estimator]] = CLASSICAL_ESTIMATORS


#: estimators built on others: ``combined`` (``tipcast.estimators.combined``, the online combination of a
#: neural model's and classical candidates' estimates; without ``neural=`` it combines the classical ones).
#: Kept apart from ``ESTIMATORS`` (the classical grid of ``tipcast benchmark``), and loaded on demand: its
#: module imports torch, which a classical run never needs.
COMPOSITE = ("combined",)
#: every registry name
NAMES = (*ESTIMATORS, *COMPOSITE)


def make_estimator(name: str, **params: object) -> Estimator:
    """A fresh (unfitted) estimator by registry name, e.g. ``make_estimator("damped-velocity", tau=8.0)``
    or ``make_estimator("combined", neural=NeuralEstimator.from_checkpoint(run))``."""
    if name == "combined":
        from tipcast.estimators.combined import CombinedEstimator  # local: loads torch (see COMPOSITE)

        return CombinedEstimator(**params)  # type: ignore[arg-type]
    try:
        cls = ESTIMATORS[name]
    except KeyError:
        raise KeyError(f"unknown estimator {name!r}; expected one of {', '.join(NAMES)}") from None
    return cls(**params)
