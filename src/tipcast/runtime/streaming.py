"""Streaming estimation: any ``Estimator`` driven by a live tick clock (the recording's rate; 30 Hz for
JIGSAWS) instead of a whole stream.

Packets arrive whenever the network delivers them: out of order, duplicated, late or never. The
``StreamingEstimator`` keeps the ones that may still be used in a fixed ring of ``capacity`` slots keyed by
``seq % capacity`` (no allocation, no growth, O(1) per packet and per tick). At tick t it hands packet t to
``estimator.step`` if it arrived before the tick, else ``None``: exactly what the offline
``estimator.estimate(stream)`` does with ``stream.received[t]``, so both give the same numbers (tested).

Causal by construction: ``tick`` reads only slot t, and a packet for a tick already past is refused as late.

The estimator's plausibility gate (``Estimator.step``) may refuse the packet of a tick (e.g. a jump from the
last accepted position): the tick then counts as lost (``last_received`` False, ``last_rejected`` the
reason) and ``implausible`` counts it by reason, exactly what the offline ``estimate`` does with the gate.

A live loop calls ``tick`` on the critical path and ``prepare`` right after it, off the critical path (in
the rest of the 33 ms frame): a neural estimator runs its forward pass there, not while the robot waits.

Safe output (``safety``, a ``LiveSafety``): each tick also runs the calibrated bound
(``tipcast.safety.ConformalBound.step``, online adaptive update on by default) and the governor
(``tipcast.safety.Governor.step``) on the estimate, in the order ``tipcast.safety.evaluate.run_safety``
does offline, so the live radius and command equal the offline ones on the same received pattern (tested).
``safe_tick`` returns them as a ``SafeTick``; ``tick`` still returns the estimate alone (the ``Receiver``
calls it) and leaves the full output in ``last``.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from tipcast.estimators.base import Estimator
from tipcast.kinematics.schema import FRAME_RATE_HZ, N_COLUMNS
from tipcast.safety import STATES, ConformalBound, Governor, Limits

#: Outcomes of ``StreamingEstimator.offer``.
STORED, LATE, DUPLICATE, TOO_EARLY = "stored", "late", "duplicate", "too_early"


@dataclass(frozen=True)
class SafeTick:
    """One tick's output: the (6,) estimate, the (2,) radius per arm (metres; ∞ before the first packet),
    the (6,) command for the robot and the (2,) governor state codes per arm (``STATES``), and whether the
    tick had its (plausible) packet."""

    estimate: np.ndarray
    radius: np.ndarray
    command: np.ndarray
    state: np.ndarray
    received: bool

    @property
    def state_names(self) -> tuple[str, str]:
        return STATES[int(self.state[0])], STATES[int(self.state[1])]


class LiveSafety:
    """The calibrated bound and the governor of one live stream.

    ``adaptive`` (default on in the live path) keeps the bound's online update (its γ); off, the bound is
    the static split-conformal lookup (γ = 0). The given bound is copied (``to_dict``/``from_dict``), so
    the caller's calibration is never changed by a run.
    """

    def __init__(self, bound: ConformalBound, limits: Limits, adaptive: bool = True,
                 r_max: float | None = None) -> None:
        if not bound.calibrated:
            raise ValueError("LiveSafety: the bound is not calibrated (safety.calibrate it first)")
        params = bound.to_dict()
        if not adaptive:
            params["gamma"] = 0.0
        self.bound = ConformalBound.from_dict(params)
        self.adaptive = adaptive and self.bound.gamma > 0
        self.limits = limits
        self.governor = Governor(limits) if r_max is None else Governor(limits, r_max=r_max)

    def reset(self) -> None:
        self.bound.reset()
        self.governor.reset()

    def settle(self, estimator: Estimator) -> None:
        """Give the bound the estimator's lost table (feedback "own") and error scales (with an error head)
        of the last (received) tick, if it owes them: before the estimator steps again, so both are the
        ones from that anchor."""
        b = self.bound
        if b.owes_table:
            b.supply_table(estimator.lost_table(b.reference.horizon) if b.feedback == "own" else None,
                           estimator.error_scales() if b.scaled else None)

    def prepare(self, estimator: Estimator | None = None) -> None:
        """Between ticks: the bound's deferred shadow work (its online update; with feedback "own" it
        first takes the estimator's lost table, which may run a neural forecast). Changes no number."""
        if estimator is not None:
            self.settle(estimator)
        self.bound.prepare()

    def step(self, frame: np.ndarray | None, estimate: np.ndarray) -> SafeTick:
        radius = self.bound.step(frame, estimate)
        command, state = self.governor.step(estimate, radius, frame is not None)
        return SafeTick(estimate, radius, command, state, frame is not None)


class StreamingEstimator:
    """Buffers arriving packets by sequence number and emits one estimate per tick.

    ``capacity`` bounds how far ahead of the current tick a packet may arrive (a packet for tick
    ``t + capacity`` or later would need a slot still owned by an earlier tick, so it is refused as
    ``too_early``). At 30 Hz the default 256 slots are 8.5 s, far beyond any playout deadline (at 1 kHz,
    0.26 s: give more). ``rate_hz``: the ticks' rate (the receiver's send-time schedule and loss-rate
    feature are in seconds).
    """

    def __init__(self, estimator: Estimator, capacity: int = 256, first_tick: int = 0,
                 safety: LiveSafety | None = None, rate_hz: float = FRAME_RATE_HZ) -> None:
        if capacity < 1 or not rate_hz > 0:
            raise ValueError(f"capacity must be >= 1 and rate_hz > 0, got {capacity}, {rate_hz}")
        self.rate_hz = float(rate_hz)
        self.estimator = estimator
        self.capacity = capacity
        self._frames = np.zeros((capacity, N_COLUMNS))
        self._seqs = np.full(capacity, -1, dtype=np.int64)
        self.first_tick = first_tick
        self.safety = safety
        self.last: SafeTick | None = None  # the last tick's full output (with ``safety``)
        self.implausible: Counter[str] = Counter()  # packets the gate refused at their tick, by reason
        self.reset()

    def reset(self) -> None:
        """Start a new stream at ``first_tick``: forget buffered packets and the estimator's state."""
        self._seqs.fill(-1)
        self.tick_index = self.first_tick  # the next tick to emit
        self.last_received = False  # whether the last emitted tick had its (plausible) packet
        self.last_rejected: str | None = None  # why the gate refused the last tick's packet, if it did
        self.implausible.clear()
        if self.safety is not None:  # the last tick's owed lost table, before the estimator forgets it
            self.safety.settle(self.estimator)
            self.safety.reset()
        self.estimator.reset()
        self.last = None

    def offer(self, seq: int, values: np.ndarray) -> str:
        """Buffer packet ``seq``; return STORED, LATE (its tick has passed), DUPLICATE or TOO_EARLY."""
        if seq < self.tick_index:
            return LATE
        if seq >= self.tick_index + self.capacity:
            return TOO_EARLY
        slot = seq % self.capacity
        if self._seqs[slot] == seq:
            return DUPLICATE
        self._frames[slot] = values
        self._seqs[slot] = seq
        return STORED

    def has(self, seq: int) -> bool:
        """Whether packet ``seq`` is buffered (for the current or a coming tick)."""
        return bool(self._seqs[seq % self.capacity] == seq)

    def tick(self, features: np.ndarray | None = None) -> np.ndarray:
        """Emit the (6,) estimate for tick ``tick_index`` (its packet if buffered, else None) and advance."""
        slot = self.tick_index % self.capacity
        # A copy: the slot is reused ``capacity`` ticks later, and an estimator may keep the frame it got.
        frame = self._frames[slot].copy() if self._seqs[slot] == self.tick_index else None
        if self.safety is not None:  # a lost table owed from the last tick, taken before the state moves on
            self.safety.settle(self.estimator)
        estimate = self.estimator.step(frame, features)
        self.last_rejected = self.estimator.last_rejected if frame is not None else None
        if self.last_rejected is not None:
            self.implausible[self.last_rejected] += 1
        self.last_received = frame is not None and self.last_rejected is None
        if self.safety is not None:  # the gate's refusal is a lost tick for the bound and the governor too
            self.last = self.safety.step(frame if self.last_received else None, estimate)
        self.tick_index += 1
        return estimate

    def safe_tick(self, features: np.ndarray | None = None) -> SafeTick:
        """``tick`` with the bound and the governor: the estimate, radius, command and state of the tick."""
        if self.safety is None:
            raise ValueError("safe_tick needs a StreamingEstimator built with safety=LiveSafety(...)")
        self.tick(features)
        assert self.last is not None
        return self.last

    @property
    def clamped(self) -> int:
        """Estimates of this stream the gate clipped to the workspace box (or replaced, if not finite)."""
        return self.estimator.gate_counts["clamped"]

    def prepare(self) -> None:
        """Between ticks, once the last estimate was emitted: let the estimator precompute what the next
        tick may need (``Estimator.prepare``; a neural estimator's forecast) and run the bound's deferred
        online update (``LiveSafety.prepare``). Changes no estimate, radius or command."""
        self.estimator.prepare()
        if self.safety is not None:
            self.safety.prepare(self.estimator)


__all__ = ["DUPLICATE", "LATE", "STORED", "TOO_EARLY", "LiveSafety", "SafeTick", "StreamingEstimator"]
