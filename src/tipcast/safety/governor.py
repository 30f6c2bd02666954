"""The safety governor: between estimator and robot, it turns (estimate, radius, received?) into the command.

Per arm (3-D), per tick, with s = min(ε_sync, v_max·Δt) the largest step and A = a_max·Δt² the largest
change of step (acceleration); Δt = 1 / ``Limits.rate_hz``, the recording's own tick (speed in m/s and
acceleration in m/s² are the same numbers at any rate; ε_sync is per tick, as the study states it):

- *tracking* (packet in) and *predicting* (lost, r ≤ r_max): move towards the estimate;
- *holding* (lost, r > r_max, or a non-finite estimate): brake at A to rest and hold;
- *rejoining* (packet in, but the command is still away from it after an outage): converge to the received
  position on a braking profile (never faster than lets it stop at the target), within the same limits.

The target moves: every desired step is the target's own motion (the estimate's last step, kept over the
jump when a packet returns) plus a braking-capped approach to the gap that is left, so the command closes
on where the target goes instead of braking onto where it was.

Safe by construction, whatever arrives: the command c and its last step u always satisfy the invariant
"c is in the box, ‖u‖ ≤ s, and braking at A from (c, u) stays in the box". Under it the braking step
d₀ = u·(1 − A/‖u‖)⁺ is always admissible (its own braking path is the tail of u's). Each tick tries the
desired step d*; if inadmissible, it bisects the segment d₀ → d* for the admissible point nearest d*, so
the step taken is always admissible — never a limit broken, only tracking lost. The limits are shrunk by
1 nm / 1 ppb inside the governor so floating-point rounding cannot cross them.

Written by hand (no library does a braking-aware step/acceleration/box governor in O(1) per tick); pure
Python floats on 3-vectors, because a dozen numpy calls on length-3 arrays cost more than the maths.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from math import hypot
from typing import Any

import numpy as np

from tipcast.kinematics.schema import FRAME_RATE_HZ
from tipcast.kinematics.trial import Trial

WAITING, TRACKING, PREDICTING, HOLDING, REJOINING = range(5)
#: state names by code (``Governor.step`` returns codes per arm)
STATES = ("waiting", "tracking", "predicting", "holding", "rejoining")
_SHRINK = 1e-9  # relative margin on step/acceleration and absolute (m) on the box, against rounding
_BISECT = 14  # bisection steps: the step taken is within 2^-14 of the segment of the best admissible one


def _arm_steps(pos: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-tick step and acceleration norms (m, m/s²) of one trial's (T, 6) positions sampled every ``dt``
    seconds: (T-1, 2), (T-2, 2)."""
    d = np.diff(pos, axis=0).reshape(-1, 2, 3)
    a = np.diff(pos, n=2, axis=0).reshape(-1, 2, 3) / dt**2
    return np.linalg.norm(d, axis=-1), np.linalg.norm(a, axis=-1)


@dataclass
class Limits:
    """Per-arm limits (left, right): step ε_sync (m per tick), v_max (m/s), a_max (m/s²), box (6,) (m), and
    the rate (Hz) of the ticks they govern (the tick period that turns v_max, a_max into per-tick limits)."""

    step: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    rate_hz: float = FRAME_RATE_HZ

    def __post_init__(self) -> None:
        self.step, self.speed, self.accel = (np.asarray(x, float).reshape(2) for x in
                                             (self.step, self.speed, self.accel))
        self.lo, self.hi = np.asarray(self.lo, float).reshape(6), np.asarray(self.hi, float).reshape(6)
        self.rate_hz = float(self.rate_hz)
        if not (np.all(self.step > 0) and np.all(self.speed > 0) and np.all(self.accel > 0)
                and np.all(self.hi > self.lo) and 0 < self.rate_hz < math.inf):
            raise ValueError(f"Limits: step, speed, accel, rate_hz must be > 0 and hi > lo, got "
                             f"{self.to_dict()}")

    @property
    def dt(self) -> float:
        """The tick period (s)."""
        return 1.0 / self.rate_hz

    @classmethod
    def from_trials(cls, trials: Sequence[Trial], q: float = 0.999, margin: float = 0.01,
                    accel_q: float | None = 1.0, shared_step: bool = True) -> Limits:
        """The training users' own motion: q-quantile of per-tick step and speed, ``accel_q``-quantile
        (None: q) of the acceleration, per arm, and the box of all their positions ± ``margin`` metres.

        The trials' own rate (they must share one) is the limits' ``rate_hz``: speed and acceleration are
        per second of that recording. Why the acceleration defaults to the training maximum: it is a second
        difference of the positions, and the surgeons break their own p99.9 once in a thousand ticks; each
        time the command lags for several ticks more (chosen on validation user C, ``experiments/governor``,
        selection 3). The step (ε_sync) stays the p99.9: it is the study's own constraint, and the study
        states it as one number for both arms: ``shared_step`` (default) gives both arms the larger arm's
        p99.9 (Knot_Tying: 3.93 mm, where the left arm's own is 3.19), so neither arm is cut below what
        the surgeons' hands do at p99.9. Chosen on validation user C: the command's lost-step RMSE over
        the raw estimate's, C's traces 100-101, damped velocity, per arm → shared: c1 1.833 → 1.405, c3
        1.295 → 1.203, c5 1.168 → 1.110, c6 1.194 → 1.170 (the pooled p99.9 of both arms, 3.62 mm: 1.642,
        1.287, 1.145, 1.194); BENCHMARKS.md "governor excess"."""
        rates = {float(t.rate_hz) for t in trials}
        if len(rates) != 1:
            raise ValueError(f"Limits.from_trials: the trials must share one rate, got {sorted(rates)} Hz")
        rate = rates.pop()
        steps, accels = zip(*(_arm_steps(t.psm_position, 1.0 / rate) for t in trials), strict=True)
        step = np.quantile(np.concatenate(steps), q, axis=0)
        if shared_step:
            step = np.full(2, step.max())
        pos = np.concatenate([t.psm_position for t in trials])
        accel = np.quantile(np.concatenate(accels), q if accel_q is None else accel_q, axis=0)
        # step / Δt (not step · rate): at 30 Hz the same floats as the limits always had
        return cls(step=step, speed=step / (1.0 / rate), accel=accel,
                   lo=pos.min(axis=0) - margin, hi=pos.max(axis=0) + margin, rate_hz=rate)

    def to_dict(self) -> dict[str, Any]:
        return {**{k: getattr(self, k).tolist() for k in ("step", "speed", "accel", "lo", "hi")},
                "rate_hz": self.rate_hz}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Limits:
        """``to_dict``'s output; a file written before the rate was recorded is JIGSAWS' (30 Hz)."""
        return cls(**{k: d[k] for k in ("step", "speed", "accel", "lo", "hi")},
                   rate_hz=d.get("rate_hz", FRAME_RATE_HZ))


def count_violations(command: np.ndarray, limits: Limits) -> int:
    """Ticks of a (T, 6) command stream that break the box, the step, the speed or the acceleration limit."""
    c = np.asarray(command, float)
    bad = np.any((c < limits.lo) | (c > limits.hi), axis=1)
    if len(c) > 1:
        steps, accels = _arm_steps(c, limits.dt)
        bad[1:] |= np.any((steps > limits.step) | (steps > limits.speed * limits.dt), axis=1)
        if len(c) > 2:
            bad[2:] |= np.any(accels > limits.accel, axis=1)
    return int(bad.sum())


class _Arm:
    """One arm's command state and admissibility test (plain floats; ``math.hypot`` for the norms)."""

    def __init__(self, s: float, A: float, lo: Sequence[float], hi: Sequence[float]) -> None:
        self.s, self.A = s * (1 - _SHRINK), A * (1 - _SHRINK)
        self.lo = [x + _SHRINK for x in lo]
        self.hi = [x - _SHRINK for x in hi]
        self.c: list[float] | None = None
        self.u = [0.0, 0.0, 0.0]
        # the target's own motion per tick (the estimate's last step, at most s), and what it is taken from
        self.motion = [0.0, 0.0, 0.0]
        self.x_prev: list[float] | None = None
        self.received_prev = False

    def observe(self, x: list[float], finite: bool, received: bool) -> None:
        """Update the target's motion from the estimate's step. A packet returning after an outage makes
        the estimate jump: that jump is the gap to close, not motion, so the last motion is kept then."""
        if not finite:
            self.x_prev, self.motion = None, [0.0, 0.0, 0.0]
        else:
            prev = self.x_prev
            if prev is not None and not (received and not self.received_prev):
                m0, m1, m2 = x[0] - prev[0], x[1] - prev[1], x[2] - prev[2]
                nm = hypot(m0, m1, m2)
                f = 1.0 if nm <= self.s else self.s / nm
                self.motion = [m0, m1, m2] if f == 1.0 else [m0 * f, m1 * f, m2 * f]
            self.x_prev = x
        self.received_prev = received

    def stop_distance(self, v: float) -> float:
        """Distance covered after a step of length v while braking at A per tick to rest."""
        m = math.floor(v / self.A)
        return m * v - self.A * m * (m + 1) / 2

    def admissible(self, d: Sequence[float]) -> bool:
        c, u = self.c, self.u
        d0, d1, d2 = d
        nd = hypot(d0, d1, d2)
        if nd > self.s or hypot(d0 - u[0], d1 - u[1], d2 - u[2]) > self.A:
            return False
        f = 1.0 + (self.stop_distance(nd) / nd if nd > 0 else 0.0)
        lo, hi = self.lo, self.hi
        for i, di in enumerate(d):
            end, nxt = c[i] + di * f, c[i] + di
            if not (lo[i] <= end <= hi[i] and lo[i] <= nxt <= hi[i]):
                return False
        return True

    def brake(self) -> list[float]:
        u = self.u
        nu = hypot(u[0], u[1], u[2])
        f = 0.0 if nu <= self.A else 1.0 - self.A / nu
        return [u[0] * f, u[1] * f, u[2] * f]

    def clip(self, x: Sequence[float]) -> list[float]:
        """``x`` clipped into the box."""
        lo, hi = self.lo, self.hi
        return [min(max(x[0], lo[0]), hi[0]), min(max(x[1], lo[1]), hi[1]), min(max(x[2], lo[2]), hi[2])]

    def desired(self, tgt: Sequence[float], motion: Sequence[float]) -> list[float]:
        """The step towards ``tgt`` (already clipped into the box) moving by ``motion`` per tick.

        The gap g = target − c − motion is what is left once the command moves with the target; it is
        closed at a relative speed that can still stop at it (v/2 + v²/2A = |g|), on top of the target's
        own motion. Planning against a *moving* target matters: capping the whole step e = target − c as
        if the target stood still makes the command brake onto a point that has already moved on, and it
        lags for ticks after every packet that returns (the excess lost-step error measured on user C).
        """
        c, u, A = self.c, self.u, self.A
        g0, g1, g2 = tgt[0] - c[0] - motion[0], tgt[1] - c[1] - motion[1], tgt[2] - c[2] - motion[2]
        ng = hypot(g0, g1, g2)
        f = 1.0
        if ng > A:
            v_cap = A * (math.sqrt(0.25 + 2.0 * ng / A) - 0.5)
            f = min(1.0, v_cap / ng)
        d0, d1, d2 = motion[0] + g0 * f, motion[1] + g1 * f, motion[2] + g2 * f
        # the nearest step within the acceleration limit (the bisection in ``move`` handles the rest)
        w0, w1, w2 = d0 - u[0], d1 - u[1], d2 - u[2]
        nw = hypot(w0, w1, w2)
        if nw > A:
            r = A / nw
            return [u[0] + w0 * r, u[1] + w1 * r, u[2] + w2 * r]
        return [d0, d1, d2]

    def move(self, d_star: list[float] | None) -> None:
        """Take ``d_star`` if admissible, else the admissible point nearest it on the segment from the
        braking step; ``None``: brake."""
        if d_star is None:
            d_star = self.brake()
        elif not self.admissible(d_star):
            d0 = self.brake()
            lo, hi = 0.0, 1.0
            for _ in range(_BISECT):
                mid = 0.5 * (lo + hi)
                if self.admissible([d0[i] + mid * (d_star[i] - d0[i]) for i in range(3)]):
                    lo = mid
                else:
                    hi = mid
            d_star = [d0[i] + lo * (d_star[i] - d0[i]) for i in range(3)]
        c = self.c
        self.c = [c[0] + d_star[0], c[1] + d_star[1], c[2] + d_star[2]]
        self.u = d_star


class Governor:
    """Command per tick from (estimate (6,), radius (2,) metres, received?); ``reset`` per stream.

    ``r_max`` (metres): above it a lost tick holds. Before the first packet there is nothing to command:
    the estimate passes through with state *waiting* (the robot is not yet driven; not scored).
    """

    def __init__(self, limits: Limits, r_max: float = 0.025) -> None:
        self.limits, self.r_max = limits, float(r_max)
        self.reset()

    def reset(self) -> None:
        lim = self.limits
        s = np.minimum(lim.step, lim.speed * lim.dt)
        A = lim.accel * lim.dt**2
        self._arms = [_Arm(float(s[a]), float(A[a]), lim.lo[3 * a:3 * a + 3].tolist(),
                           lim.hi[3 * a:3 * a + 3].tolist()) for a in range(2)]

    def start_at(self, command: np.ndarray) -> None:
        """Start (after ``reset``) at rest at the (6,) ``command``, clipped into the box, instead of at the
        first packet: a patient side taking over a robot that already stands somewhere."""
        c = np.asarray(command, float).reshape(6).tolist()
        for a, arm in enumerate(self._arms):
            arm.c = arm.clip(c[3 * a:3 * a + 3])
            arm.u = [0.0, 0.0, 0.0]

    def step(self, estimate: np.ndarray, radius: np.ndarray, received: bool) -> tuple[np.ndarray, np.ndarray]:
        """Consume one tick; return the (6,) command and the (2,) state codes (``STATES``)."""
        est = np.asarray(estimate, float).tolist()
        rad = np.asarray(radius, float).tolist()
        cmd, states = [0.0] * 6, [WAITING, WAITING]
        for a, arm in enumerate(self._arms):
            x = est[3 * a:3 * a + 3]
            finite = math.isfinite(x[0]) and math.isfinite(x[1]) and math.isfinite(x[2])
            arm.observe(x, finite, received)
            if arm.c is None:
                if received and finite:  # the first packet: start at rest there (clipped into the box)
                    arm.c = arm.clip(x)
                    states[a] = TRACKING
                cmd[3 * a:3 * a + 3] = arm.c if arm.c is not None else x
                continue
            if not finite or (not received and not rad[a] <= self.r_max):  # NaN radius holds too
                arm.move(None)
                states[a] = HOLDING
            else:
                tgt = arm.clip(x)
                arm.move(arm.desired(tgt, arm.motion))
                c = arm.c
                off = hypot(c[0] - tgt[0], c[1] - tgt[1], c[2] - tgt[2])
                states[a] = (PREDICTING if not received else TRACKING if off <= 1e-9 else REJOINING)
            cmd[3 * a:3 * a + 3] = arm.c
        return np.array(cmd), np.array(states, dtype=np.int8)
