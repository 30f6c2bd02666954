"""The plausibility gate: nothing absurd reaches an estimator, nothing absurd leaves it.

A packet can be well-formed, correctly tagged and still absurd (a sender bug, a corrupt sensor, an
attacker holding the key or a receiver run ``insecure``): one frame of 1e308 used to make every estimate
1e308, and kalman-ca NaN for the rest of the stream. The gate is learned by ``Estimator.fit`` from the
training users' trials and checks every frame before the estimator sees it, in this order (the first failed
check is the frame's reason, one of ``REASONS``):

- ``physical``: any of the 76 values beyond the loader's physical bound (``schema.column_bounds``:
  |position| > 10 m, |linear velocity| > 100 m/s, ...), the same limits a data file is refused for;
- ``box``: a PSM tool-tip coordinate outside the workspace box, the training positions' range widened by
  ``MARGIN_M`` on every side;
- ``speed``: an arm's linear speed (norm of its velocity columns) above ``FACTOR`` x the training maximum;
- ``step``: a PSM coordinate that moved more than ``FACTOR`` x (the largest one-frame step in training) x k
  since the last accepted frame, k frames ago. A 30-frame outage legitimately moves 30 times as far as one
  frame; since a k-frame displacement is a sum of k one-frame steps, the limit never rejects a genuine
  frame that the one-frame limit would not (and a genuine stream recovers from any forged anchor after at
  most box size / step limit frames, ~20 ticks).

A rejected frame is treated exactly like a lost packet. The estimator's output is clipped to the same box
(a non-finite output becomes the clipped training mean), the last line of defence for extrapolations that
run out of the workspace.

Why these numbers (measured on JIGSAWS Knot_Tying and Needle_Passing, gate learned on the training users B,
D, F, G, H): the validation and test users' positions leave the training box by at most 1.6 cm, their
largest one-frame step is 1.53 x and their largest speed 1.37 x the training maximum. ``MARGIN_M`` = 5 cm
and ``FACTOR`` = 3 leave about 3 x and 2 x headroom over that, so no genuine frame of any user is rejected
(tested on all trials of both tasks), while still refusing a 5 cm jump within one frame, a 1e6 or a 1e308.

Written by hand: a handful of numpy comparisons; no library does "learned bounds with a gap-scaled step".
The offline path (``admit``) is vectorised and gives exactly the per-tick path's decisions (``GateState``):
both call the same ``reasons`` and compare the same float expressions.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tipcast.kinematics.schema import ARMS, SCHEMA, column_bounds, field
from tipcast.kinematics.trial import Trial

#: Why a frame was refused, in the order the checks run (index + 1 is the code ``reasons`` returns).
REASONS = ("physical", "box", "speed", "step")
#: Workspace margin (metres) around the training users' PSM positions: other users reach 1.6 cm beyond.
MARGIN_M = 0.05
#: Limits are the training extremes times this: other users reach 1.53 x the training extremes.
FACTOR = 3.0

_BOUNDS = column_bounds()
_VELOCITY = np.stack([np.arange(76)[field(arm, "linear_velocity")] for arm in ARMS])  # (4 arms, 3)
_POS = SCHEMA.psm_position


def _speed_sq(frames: np.ndarray) -> np.ndarray:
    """(..., 4) squared linear speed of each arm (m²/s²), the sum written out so that one frame and a
    stack of frames add in the same order (bit-identical decisions live and offline)."""
    v = frames[..., _VELOCITY]
    return v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2]


@dataclass(frozen=True)
class PlausibilityGate:
    """Learned limits (``learn``); ``GateState`` applies them tick by tick, ``admit`` to a whole stream."""

    low: np.ndarray  # (6,) workspace box, metres (margin included)
    high: np.ndarray  # (6,)
    step_per_frame: float  # metres a PSM coordinate may move per frame since the last accepted frame
    speed_limit: np.ndarray  # (4,) m/s per arm, in ``ARMS`` order
    margin_m: float = MARGIN_M
    factor: float = FACTOR

    @classmethod
    def learn(cls, trials: Iterable[Trial], margin_m: float = MARGIN_M, factor: float = FACTOR
              ) -> PlausibilityGate:
        """The gate of the training trials (their frames as recorded, every tick, lost or not)."""
        if margin_m < 0 or factor <= 1:
            raise ValueError(f"margin_m must be >= 0 and factor > 1, got {margin_m}, {factor}")
        trials = list(trials)
        if not trials:
            raise ValueError("cannot learn a plausibility gate from no training trials")
        pos = np.concatenate([t.psm_position for t in trials])
        steps = [np.abs(np.diff(t.psm_position, axis=0)).max(initial=0.0) for t in trials]
        speed = np.sqrt(np.concatenate([_speed_sq(t.frames) for t in trials]).max(axis=0))
        return cls(low=pos.min(axis=0) - margin_m, high=pos.max(axis=0) + margin_m,
                   step_per_frame=factor * float(max(steps)), speed_limit=factor * speed,
                   margin_m=float(margin_m), factor=float(factor))

    def __post_init__(self) -> None:
        object.__setattr__(self, "_speed_limit_sq", self.speed_limit * self.speed_limit)
        # ``frame_code``'s fast path: the physical and the box check as one interval per column (a frame
        # inside passes both; one outside, or NaN, takes the slow path, which names the check it fails)
        lo, hi = -_BOUNDS.astype(float), _BOUNDS.astype(float)
        lo[_POS], hi[_POS] = np.maximum(lo[_POS], self.low), np.minimum(hi[_POS], self.high)
        object.__setattr__(self, "_fast_lo", lo)
        object.__setattr__(self, "_fast_hi", hi)

    # -- the checks ---------------------------------------------------------------------------------------
    # A NaN compares False everywhere, so "not within" (rather than "beyond") also refuses it.
    def reasons(self, frames: np.ndarray) -> np.ndarray:
        """(n,) code of each frame's first failed frame-local check: 0 plausible, i + 1 for ``REASONS[i]``
        (the ``step`` check needs the stream's history: ``GateState`` / ``admit``). ``frame_code`` is the
        same for one frame, faster."""
        frames = np.atleast_2d(frames)
        pos = frames[:, _POS]
        physical = ~(np.abs(frames) <= _BOUNDS).all(axis=1)
        box = ~((pos >= self.low) & (pos <= self.high)).all(axis=1)
        with np.errstate(over="ignore", invalid="ignore"):  # an absurd value squares to inf: refused anyway
            speed = ~(_speed_sq(frames) <= self._speed_limit_sq).all(axis=1)
        return np.select([physical, box, speed], [1, 2, 3], 0)

    def frame_code(self, frame: np.ndarray) -> int:
        """``reasons`` of one (76,) frame, short-circuiting (the live path runs it per packet)."""
        if ((frame >= self._fast_lo) & (frame <= self._fast_hi)).all():  # the usual packet
            return 0 if (_speed_sq(frame) <= self._speed_limit_sq).all() else 3
        if not (np.abs(frame) <= _BOUNDS).all():
            return 1
        pos = frame[_POS]
        if not ((pos >= self.low).all() and (pos <= self.high).all()):
            return 2
        if not (_speed_sq(frame) <= self._speed_limit_sq).all():  # |v| <= 100 m/s here: no overflow
            return 3
        return 0

    def step_ok(self, position: np.ndarray, anchor: np.ndarray, k: np.ndarray | int) -> np.ndarray | bool:
        """Whether a move from ``anchor`` (the last accepted position) to ``position`` k frames later is
        within the step limit (broadcasts over leading axes)."""
        return np.abs(position - anchor).max(axis=-1) <= self.step_per_frame * k

    def admit(self, frames: np.ndarray, received: np.ndarray, codes: np.ndarray | None = None
              ) -> tuple[np.ndarray, Counter[str]]:
        """The received mask of a whole stream with the implausible frames removed, and their reasons.

        Exactly ``GateState`` tick by tick: a fast vectorised pass that compares each candidate with the
        previous one, exact as long as nothing fails the step check (every genuine stream); from the first
        step failure on, the anchor is the last *accepted* frame, so the rest runs sequentially.
        ``codes``: ``reasons(frames)`` if the caller has it already.
        """
        codes = np.where(received, self.reasons(frames) if codes is None else codes, 0)
        counts = Counter({REASONS[c - 1]: int((codes == c).sum()) for c in np.unique(codes) if c})
        admitted = received & (codes == 0)
        idx = np.flatnonzero(admitted)
        if len(idx) < 2:
            return admitted, counts
        pos = frames[idx][:, _POS]
        ok = self.step_ok(pos[1:], pos[:-1], np.diff(idx))
        if ok.all():
            return admitted, counts
        first = int(np.argmin(ok)) + 1  # candidates before it were all accepted, as tick by tick
        anchor, t_anchor = pos[first - 1], idx[first - 1]
        for j in range(first, len(idx)):
            if self.step_ok(pos[j], anchor, idx[j] - t_anchor):
                anchor, t_anchor = pos[j], idx[j]
            else:
                admitted[idx[j]] = False
                counts["step"] += 1
        return admitted, counts

    # -- the output ---------------------------------------------------------------------------------------
    def clamp(self, estimates: np.ndarray, fallback: np.ndarray) -> tuple[np.ndarray, int]:
        """``estimates`` ((6,) or (T, 6)) clipped to the box, a non-finite row replaced by ``fallback``
        (clipped too); and how many rows changed."""
        out = np.atleast_2d(estimates)
        bad = ~np.isfinite(out).all(axis=1)
        outside = bad | ((out < self.low) | (out > self.high)).any(axis=1)
        n = int(outside.sum())
        if n:
            out = np.where(bad[:, None], fallback, out)
            out = np.clip(out, self.low, self.high)
        return (out.reshape(np.shape(estimates)) if n else estimates), n

    # -- saved with the fitted estimator ------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values (``from_dict`` inverts it exactly)."""
        return {"low": self.low.tolist(), "high": self.high.tolist(), "step_per_frame": self.step_per_frame,
                "speed_limit": self.speed_limit.tolist(), "margin_m": self.margin_m, "factor": self.factor}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PlausibilityGate:
        return cls(low=np.array(d["low"], float), high=np.array(d["high"], float),
                   step_per_frame=float(d["step_per_frame"]), speed_limit=np.array(d["speed_limit"], float),
                   margin_m=float(d["margin_m"]), factor=float(d["factor"]))

    def __eq__(self, other: object) -> bool:  # the arrays make the dataclass's own __eq__ ambiguous
        return isinstance(other, PlausibilityGate) and self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]  # equal by value, mutable arrays: not hashable


class GateState:
    """The gate applied to one stream tick by tick: the anchor (last accepted position) and its age."""

    def __init__(self, gate: PlausibilityGate) -> None:
        self.gate = gate
        self.reset()

    def reset(self) -> None:
        self._anchor: np.ndarray | None = None
        self._k = 0  # ticks since the anchor's tick
        self.counts: Counter[str] = Counter()  # rejected frames by reason, and "clamped" outputs

    def admit(self, frame: np.ndarray | None) -> str | None:
        """One tick (``frame`` None: nothing arrived). Return the reason the frame is refused, or None
        (accepted, or nothing to accept). Call exactly once per tick."""
        self._k += 1
        if frame is None:
            return None
        code = self.gate.frame_code(frame)
        position = frame[_POS]
        if code == 0 and self._anchor is not None and not self.gate.step_ok(position, self._anchor, self._k):
            code = len(REASONS)  # "step"
        if code:
            reason = REASONS[code - 1]
            self.counts[reason] += 1
            return reason
        self._anchor, self._k = position.copy(), 0
        return None

    def clamp(self, estimate: np.ndarray, fallback: np.ndarray) -> np.ndarray:
        g = self.gate
        if (estimate >= g.low).all() and (estimate <= g.high).all():  # the usual tick (False for a NaN)
            return estimate
        out, n = g.clamp(estimate, fallback)
        if n:
            self.counts["clamped"] += n
        return out


__all__ = ["FACTOR", "MARGIN_M", "REASONS", "GateState", "PlausibilityGate"]
