"""One causal interface for everything that estimates PSM tool-tip positions.

scikit-learn's contract: construct with typed parameters only, stored unchanged (``get_params(deep=True)`` /
``set_params``; ``sklearn.base.clone`` gives an unfitted copy with equal parameters), ``fit`` on training
streams, then ``estimate`` a whole stream or ``step`` one tick. What ``fit`` learns lives in
attributes with a trailing underscore (``mean_position_``, ``gain_``, ...) that exist only after ``fit``;
before it, ``reset`` / ``step`` / ``estimate`` raise ``NotFittedError`` instead of predicting with defaults.

The public methods are defined here once (they check the contract); subclasses implement ``_fit``,
``_reset``, ``_step`` and, where they vectorise it, ``_estimate``. ``estimate`` is, by default, literally
``reset`` then ``step`` at every tick, so an estimate at tick t cannot depend on a packet after t. A
vectorised ``_estimate`` must stay equal to the step loop (tests check it).

Every estimator is guarded by a plausibility gate (``tipcast.estimators.gate``) that ``fit`` learns from the
training trials (fitted attribute ``gate_``): ``step`` and ``estimate`` drop an implausible frame before the
subclass sees it (it counts as lost) and clip the subclass's output to the workspace box, so whatever
arrives, the output is finite and inside the box. The per-stream counts (``gate_counts``: refused frames by
reason, ``clamped`` outputs) restart with ``reset``. An estimator that was never fitted on trials (a neural
network built with ``from_parts`` and not ``fit``) has no gate and runs unguarded.
"""

from __future__ import annotations

import copy
import inspect
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Sequence
from dataclasses import replace
from typing import Any, Self

import numpy as np

from tipcast.estimators.gate import REASONS as GATE_REASONS
from tipcast.estimators.gate import GateState, PlausibilityGate
from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream

N_TARGETS = len(SCHEMA.psm_position)


class NotFittedError(ValueError, AttributeError):
    """An estimator was used before ``fit`` (scikit-learn's ``NotFittedError``, which scikit-learn, a
    test-only dependency here, defines with the same two bases)."""


class Estimator(ABC):
    """Base class: a causal, per-tick estimator of the 6 PSM tool-tip coordinates (metres).

    Fitted attributes (set by ``fit``, all at once): ``mean_position_`` (the output before the first packet
    of a stream, which is not scored), ``gate_`` (the ``PlausibilityGate``) plus what the subclass's
    ``_fit`` returns.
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

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor's parameters, e.g. ``{"gain": None, "tau": 8.0}`` (``type(est)(**est.get_params(
        deep=False))`` is an unfitted copy: what ``sklearn.base.clone`` builds). ``deep``: also a nested
        estimator's parameters as ``name__param`` (``combined``'s ``neural__beyond_horizon``)."""
        out: dict[str, Any] = {}
        for n in self._param_names():
            value = getattr(self, n)
            if deep and hasattr(value, "get_params") and not isinstance(value, type):
                out.update((f"{n}__{k}", v) for k, v in value.get_params().items())
            out[n] = value
        return out

    def set_params(self, **params: Any) -> Self:
        """Change constructor parameters (validated as the constructor does; ``name__param`` reaches a
        nested estimator's). What ``fit`` learnt depended on the old values, so it is forgotten: ``fit``
        again before estimating."""
        names = self._param_names()
        own = {k: v for k, v in params.items() if "__" not in k}
        nested: dict[str, dict[str, Any]] = {}
        for k, v in params.items():
            if "__" in k:
                head, sub = k.split("__", 1)
                nested.setdefault(head, {})[sub] = v
        unknown = sorted(set(own) - set(names)) + sorted(
            f"{k}__..." for k in nested if k not in names or not hasattr(getattr(self, k), "set_params"))
        if unknown:
            raise ValueError(f"{type(self).__name__}: unknown parameter(s) {', '.join(unknown)}; "
                             f"expected {', '.join(names) or 'none'}")
        merged = {**self.get_params(deep=False), **own}
        type(self)(**merged)  # raises on a bad value before anything here changes
        for k, sub in nested.items():
            getattr(self, k).set_params(**sub)
        for k, v in own.items():
            setattr(self, k, v)
        self._forget_fit()
        return self

    def _forget_fit(self) -> None:
        for k in [k for k in vars(self) if k.endswith("_") and not k.startswith("_")]:
            delattr(self, k)

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params(deep=False).items())
        return f"{type(self).__name__}({args})"

    # -- fitting ------------------------------------------------------------------------------------------
    def fit(self, streams: Sequence[ReceivedStream]) -> Self:
        """Learn from training streams (truth available): the mean position, then the subclass's part."""
        streams = list(streams)
        if not streams:
            raise ValueError(f"{self.name}: fit needs at least one training stream, got none")
        fitted = self._fit(streams)
        fitted["mean_position_"] = np.concatenate([s.truth for s in streams]).mean(axis=0)
        # each training trial once (several streams may carry the same trial)
        fitted["gate_"] = PlausibilityGate.learn({s.trial.name: s.trial for s in streams}.values())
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

    def fitted_params(self) -> dict[str, Any]:
        """Parameters learned by ``fit`` (for reports), e.g. ``{"gain": 0.9, "tau": 8.1, "gate": {...}}``:
        the subclass's ``_fitted_params`` and the gate as a plain dict (``set_gate(PlausibilityGate.
        from_dict(params["gate"]))`` restores it)."""
        self._check_fitted("fitted_params")
        params: dict[str, Any] = self._fitted_params()
        if "gate_" in self.__dict__:
            params["gate"] = self.gate_.to_dict()
        return params

    def _fitted_params(self) -> dict[str, Any]:
        """The subclass's learned parameters for reports. Default: none."""
        return {}

    def set_gate(self, gate: PlausibilityGate | None) -> Self:
        """Guard this (fitted) estimator with ``gate`` (None: unguarded), e.g. a saved one or a copy's."""
        self._check_fitted("set_gate")
        if gate is None:
            self.__dict__.pop("gate_", None)
        else:
            self.gate_ = gate
        self.reset()
        return self

    def implausible(self, frame: np.ndarray) -> str | None:
        """Why ``frame`` is implausible on its own (``gate.REASONS`` but "step", which needs the stream),
        or None: for a receiver that drops such packets on arrival. None without a gate."""
        gate = self.__dict__.get("gate_")
        if gate is None:
            return None
        code = gate.frame_code(frame)
        return GATE_REASONS[code - 1] if code else None

    def admitted(self, stream: ReceivedStream) -> np.ndarray:
        """(T,) the ticks whose packet reaches the estimator: ``stream.received`` less the frames its gate
        refuses (``estimate`` treats those as lost). What the bound and the governor must treat as received
        offline, as ``step``'s ``last_received`` does live. ``stream.received`` itself without a gate."""
        gate = self.__dict__.get("gate_")
        if gate is None:
            return np.asarray(stream.received, bool)
        return gate.admit(stream.trial.frames, stream.received)[0]

    # -- estimating ---------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the current stream (call before the first tick of a new stream)."""
        self._check_fitted("reset")
        gate = self.__dict__.get("gate_")
        self._gate = None if gate is None else GateState(gate)
        self.last_rejected: str | None = None  # why the last step's frame was refused (None: it was not)
        self._reset()

    @property
    def gate_counts(self) -> Counter[str]:
        """This stream's refused frames by reason and ``clamped`` outputs (since ``reset`` / ``estimate``)."""
        gate = self.__dict__.get("_gate")
        return Counter() if gate is None else gate.counts

    def step(self, frame: np.ndarray | None, features: np.ndarray | None = None) -> np.ndarray:
        """Consume tick t: ``frame`` is packet t's 76 values or None if lost; return the (6,) estimate.

        An implausible frame is handed on as None (``last_rejected`` says why); the output is clipped to the
        workspace box."""
        if "mean_position_" not in self.__dict__:  # inlined check: this runs at every live tick
            self._check_fitted("step")
        gate = self._gate
        if gate is None:
            return self._step(frame, features)
        self.last_rejected = gate.admit(frame)
        out = self._step(None if self.last_rejected else frame, features)
        return gate.clamp(out, self.mean_position_)

    def prepare(self) -> None:
        """Precompute, between ticks, what the next ``step`` may need (a live loop calls it right after
        emitting a tick's estimate, off the critical path). Default: nothing (a classical estimator's step
        is already O(1)). It must never change any estimate, only when the work is done."""
        return None  # a deliberate no-op default, not an abstract method: most estimators need nothing

    def lost_table(self, horizon: int) -> np.ndarray:
        """(horizon, 6): what ``step(None)`` would return at each of the next ``horizon`` ticks were they all
        lost, without changing the state (clipped by the gate as ``step`` clips). At a received tick these
        are the estimator's own shadow forecasts from that anchor: the safe output scores them when later
        packets arrive (``tipcast.safety`` ``feedback="own"``)."""
        self._check_fitted("lost_table")
        if horizon < 1:
            raise ValueError(f"lost_table: horizon must be >= 1, got {horizon}")
        out = self._lost_table(int(horizon))
        gate = self.__dict__.get("gate_")
        return out if gate is None else gate.clamp(out, self.mean_position_)[0]

    def _lost_table(self, horizon: int) -> np.ndarray:
        """Default: step a deep copy (correct for any estimator; the ones here override it with a formula)."""
        twin = copy.deepcopy(self)
        return np.stack([twin._step(None, None) for _ in range(horizon)])

    def lost_tables(self, stream: ReceivedStream, horizon: int) -> np.ndarray:
        """(T, horizon, 6): ``lost_table(horizon)`` after every tick whose packet reached the estimator (the
        gate's refusals excluded), NaN at the other ticks: the estimator's own shadow forecasts of a whole
        stream. By default one ``step`` per tick; an estimator may vectorise it (``_lost_tables``, or
        ``_lost_tables_scales`` with its error scales; same numbers: tested)."""
        return self.lost_tables_and_scales(stream, horizon, scales=False)[0]

    def lost_tables_and_scales(self, stream: ReceivedStream, horizon: int, scales: bool = True
                               ) -> tuple[np.ndarray, np.ndarray | None]:
        """(``lost_tables``, ``error_scale_tables`` or None), from one pass where the estimator can share
        it (a neural model's forecasts give both)."""
        self._check_fitted("lost_tables")
        cls = type(self)
        if (cls._lost_tables is Estimator._lost_tables
                and cls._lost_tables_scales is Estimator._lost_tables_scales):  # not vectorised
            return self._lost_tables(stream, horizon), (self.error_scale_tables(stream) if scales else None)
        gated, _ = self._gated(stream)
        out, sc = self._lost_tables_scales(gated, horizon, scales)
        gate = self.__dict__.get("gate_")
        if gate is not None:
            rows = gated.received
            out[rows] = gate.clamp(out[rows].reshape(-1, N_TARGETS), self.mean_position_)[0].reshape(
                out[rows].shape)
        return out, sc

    def _lost_tables_scales(self, stream: ReceivedStream, horizon: int, scales: bool
                            ) -> tuple[np.ndarray, np.ndarray | None]:
        return self._lost_tables(stream, horizon), (self._error_scale_tables(stream) if scales else None)

    # -- the error head's scales (a neural model's difficulty score for the error bound) -------------------
    @property
    def error_head_steps(self) -> int:
        """H_s, the steps an error head gives scales for (``error_scales``); 0: no error head."""
        return 0

    def error_scales(self) -> np.ndarray | None:
        """(H, 2) the error head's s (metres) per step k = 1..H and arm at the current anchor (the last
        admitted packet), or None: the estimator has no error head (every classical one), or no packet yet."""
        self._check_fitted("error_scales")
        return self._error_scales()

    def _error_scales(self) -> np.ndarray | None:
        return None

    def error_scale_tables(self, stream: ReceivedStream) -> np.ndarray | None:
        """(T, H, 2): ``error_scales`` after every admitted tick (NaN elsewhere), or None without a head."""
        self._check_fitted("error_scale_tables")
        if type(self)._error_scale_tables is Estimator._error_scale_tables:
            return None
        return self._error_scale_tables(self._gated(stream)[0])

    def _error_scale_tables(self, stream: ReceivedStream) -> np.ndarray | None:
        return None

    def _lost_tables(self, stream: ReceivedStream, horizon: int) -> np.ndarray:
        """Default: ``step`` (gate included) through the stream, ``lost_table`` at each admitted tick."""
        T = len(stream)
        out = np.full((T, horizon, N_TARGETS), np.nan)
        self.reset()
        frames, received, features = stream.trial.frames, stream.received, stream.features
        for t in range(T):
            frame = frames[t] if received[t] else None
            self.step(frame, features[t])
            if frame is not None and self.last_rejected is None:
                out[t] = self.lost_table(horizon)
        return out

    def estimate(self, stream: ReceivedStream) -> np.ndarray:
        """T x 6 estimates of a whole stream, causally: the same numbers as ``reset`` and ``step`` per tick,
        the gate included (implausible frames removed from the received mask, the output clipped)."""
        self._check_fitted("estimate")
        gate = self.__dict__.get("gate_")
        if gate is None:
            return self._estimate(stream)
        stream, counts = self._gated(stream)
        out, clamped = gate.clamp(self._estimate(stream), self.mean_position_)
        if clamped:
            counts["clamped"] = clamped
        self.reset()  # this stream's counts, readable as ``gate_counts`` (a fresh state, as after a stream)
        self._gate.counts.update(counts)
        return out

    def _gated(self, stream: ReceivedStream) -> tuple[ReceivedStream, Counter[str]]:
        """The stream as the gate lets it reach the estimator, and the refusals by reason (no gate: as is)."""
        gate = self.__dict__.get("gate_")
        if gate is None:
            return stream, Counter()
        frames = stream.trial.frames
        codes = gate.reasons(frames)
        admitted, counts = gate.admit(frames, stream.received, codes)
        # A refused frame reaches the estimator as a lost packet does: not received, all zeros. An absurd
        # frame at a lost tick (only an offline stream has one) is zeroed too: a vectorised estimator may
        # read a lost tick's frame and multiply it by the mask, and 1e308 * 0 is not 0 once it overflowed.
        wipe = ~admitted & (stream.received | (codes != 0))
        if wipe.any():
            frames = np.where(wipe[:, None], 0.0, frames)
            stream = replace(stream, trial=replace(stream.trial, frames=frames), received=admitted)
        return stream, counts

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
