"""One causal interface for everything that estimates PSM tool-tip positions.

scikit-learn's contract: construct with typed parameters only (``get_params`` / ``set_params``), ``fit`` on
training streams, then ``estimate`` a whole stream or ``step`` one tick. What ``fit`` learns lives in
attributes with a trailing underscore (``mean_position_``, ``gain_``, ...) that exist only after ``fit``;
before it, ``reset`` / ``step`` / ``estimate`` raise ``NotFittedError`` instead of predicting with defaults.

The public methods are defined here once (they check the contract); subclasses implement ``_fit``,
``_reset``, ``_step`` and, where they vectorise it, ``_estimate``. ``estimate`` is, by default, literally
``reset`` then ``step`` at every tick, so an estimate at tick t cannot depend on a packet after t. A
vectorised ``_estimate`` must stay equal to the step loop (tests check it).
"""

from __future__ import annotations

import inspect
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any, Self

import numpy as np

from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream

N_TARGETS = len(SCHEMA.psm_position)


class NotFittedError(ValueError, AttributeError):
    """An estimator was used before ``fit`` (scikit-learn's ``NotFittedError``, which scikit-learn, a
    test-only dependency here, defines with the same two bases)."""


class Estimator(ABC):
    """Base class: a causal, per-tick estimator of the 6 PSM tool-tip coordinates (metres).

    Fitted attributes (set by ``fit``, all at once): ``mean_position_`` (the output before the first packet
    of a stream, which is not scored) plus what the subclass's ``_fit`` returns.
    """

    #: registry / CLI name, e.g. "hold-last"
    name: str = "estimator"

    # -- parameters ---------------------------------------------------------------------------------------
    # Written by hand: scikit-learn's BaseEstimator does the same by the same introspection, but the
    # runtime must not depend on scikit-learn (a dev-only dependency) for these few lines.
    @classmethod
    def _param_names(cls) -> list[str]:
        params = inspect.signature(cls.__init__).parameters.values()
        variadic = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
        return [p.name for p in params if p.name != "self" and p.kind not in variadic]

    def get_params(self) -> dict[str, Any]:
        """The constructor's parameters, e.g. ``{"gain": None, "tau": 8.0}`` (``type(est)(**params)`` is an
        unfitted copy)."""
        return {n: getattr(self, n) for n in self._param_names()}

    def set_params(self, **params: Any) -> Self:
        """Change constructor parameters (validated as the constructor does). What ``fit`` learnt depended
        on the old values, so it is forgotten: ``fit`` again before estimating."""
        names = self._param_names()
        unknown = sorted(set(params) - set(names))
        if unknown:
            raise ValueError(f"{type(self).__name__}: unknown parameter(s) {', '.join(unknown)}; "
                             f"expected {', '.join(names) or 'none'}")
        merged = {**self.get_params(), **params}
        type(self)(**merged)  # raises on a bad value before anything here changes
        for k, v in params.items():
            setattr(self, k, v)
        self._forget_fit()
        return self

    def _forget_fit(self) -> None:
        for k in [k for k in vars(self) if k.endswith("_") and not k.startswith("_")]:
            delattr(self, k)

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    # -- fitting ------------------------------------------------------------------------------------------
    def fit(self, streams: Sequence[ReceivedStream]) -> Self:
        """Learn from training streams (truth available): the mean position, then the subclass's part."""
        streams = list(streams)
        if not streams:
            raise ValueError(f"{self.name}: fit needs at least one training stream, got none")
        fitted = self._fit(streams)
        fitted["mean_position_"] = np.concatenate([s.truth for s in streams]).mean(axis=0)
        # Set together, after everything was computed: a fit that raises leaves the estimator as it was.
        self.__dict__.update(fitted)
        self.reset()
        return self

    def _fit(self, streams: list[ReceivedStream]) -> dict[str, Any]:
        """What the subclass learns, as ``{"attribute_": value}``. Default: nothing beyond the mean."""
        return {}

    def __getattr__(self, attr: str) -> Any:
        # Only reached when normal lookup fails: a fitted attribute asked for before ``fit`` gets a clear
        # error (still an AttributeError, so ``hasattr(est, "gain_")`` is False until fitted).
        if attr.endswith("_") and not attr.startswith("_"):
            raise NotFittedError(f"{type(self).__name__}.{attr} does not exist yet: call "
                                 "fit(training_streams) first")
        if isinstance(getattr(type(self), attr, None), property):  # a property reading fitted state
            self._check_fitted(f"reading .{attr}")
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {attr!r}")

    def _check_fitted(self, what: str) -> None:
        if "mean_position_" not in self.__dict__:
            raise NotFittedError(f"{type(self).__name__} is not fitted: call fit(training_streams) before "
                                 f"{what}")

    def fitted_params(self) -> dict[str, float]:
        """Parameters learned by ``fit`` (for reports), e.g. ``{"gain": 0.9, "tau": 8.1}``. Default: none."""
        self._check_fitted("fitted_params")
        return {}

    # -- estimating ---------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the current stream (call before the first tick of a new stream)."""
        self._check_fitted("reset")
        self._reset()

    def step(self, frame: np.ndarray | None, features: np.ndarray | None = None) -> np.ndarray:
        """Consume tick t: ``frame`` is packet t's 76 values or None if lost; return the (6,) estimate."""
        if "mean_position_" not in self.__dict__:  # inlined check: this runs at every live tick
            self._check_fitted("step")
        return self._step(frame, features)

    def prepare(self) -> None:
        """Precompute, between ticks, what the next ``step`` may need (a live loop calls it right after
        emitting a tick's estimate, off the critical path). Default: nothing (a classical estimator's step
        is already O(1)). It must never change any estimate, only when the work is done."""
        return None  # a deliberate no-op default, not an abstract method: most estimators need nothing

    def estimate(self, stream: ReceivedStream) -> np.ndarray:
        """T x 6 estimates of a whole stream, causally."""
        self._check_fitted("estimate")
        return self._estimate(stream)

    @abstractmethod
    def _reset(self) -> None:
        """Clear the per-stream state."""

    @abstractmethod
    def _step(self, frame: np.ndarray | None, features: np.ndarray | None) -> np.ndarray:
        """One tick (see ``step``); the estimator is fitted."""

    def _estimate(self, stream: ReceivedStream) -> np.ndarray:
        """Default: one ``step`` per tick. Subclasses may vectorise it (same numbers)."""
        self.reset()
        out = np.empty((len(stream), N_TARGETS))
        frames, received, features = stream.trial.frames, stream.received, stream.features
        for t in range(len(stream)):
            out[t] = self._step(frames[t] if received[t] else None, features[t])
        return out
