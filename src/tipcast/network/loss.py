"""Packet-loss models: which packets of a stream are lost.

Every model has ``sample(n, rng) -> bool array`` (True = lost) and an analytic ``loss_rate``; the
Markov models also have an analytic ``mean_loss_run`` / ``mean_received_run``.

Models
- ``MarkovLossModel``: any finite Markov chain over per-packet states plus the set of states whose packet
  is lost. The state of packet t+1 is drawn from row ``state(t)`` of the transition matrix. This covers
  the study's verbatim matrix (``study_matrix``) and netem's 4-state GI model (``netem_4state``).
- ``PeriodLossModel``: a hidden two-period (gap / burst) chain with geometric period lengths and an
  independent per-packet loss probability in each period. Covers the protocol's burst/gap reading
  (``BurstGapConfig``, presets ``CONDITIONS``) and netem's Gilbert-Elliott model (``netem_gemodel``).
  It samples period lengths directly (vectorised), which is why it is a class of its own; ``to_markov``
  gives the equivalent 4-state chain S1..S4 for the analytic run lengths.
- ``BernoulliLoss``: independent losses (netem ``loss random P`` with optional netem correlation).

The named constructors (``study_matrix``, ``netem_4state``, ``netem_gemodel``) and the protocol's presets
(``BurstGapConfig``, ``CONDITIONS``) are in ``tipcast.network.conditions``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from scipy.signal import lfilter

# netem stores every probability as a 32-bit integer (tc: rint(p * UINT32_MAX)) and compares it with a
# uniform u32 draw, so the probability the kernel really applies is a / 2**32.
_U32_MAX = 4294967295
_TWO32 = 4294967296.0


def u32(p: float) -> int:
    """A probability as tc sends it to the kernel: ``rint(p * UINT32_MAX)``."""
    return int(np.rint(p * _U32_MAX))


def netem_prob(p: float) -> float:
    """The probability netem applies for ``rnd < u32(p)``, with ``rnd`` a uniform u32."""
    return u32(p) / _TWO32


@runtime_checkable
class LossModel(Protocol):
    """What the channel needs from a loss model."""

    @property
    def loss_rate(self) -> float: ...

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray: ...


def sample_replicas(model: LossModel, n: int, replicas: int, rng: np.random.Generator) -> np.ndarray:
    """(replicas, n) independent loss traces of ``model`` (batched where the model supports it)."""
    batch = getattr(model, "sample_batch", None)
    if batch is not None:
        return batch(n, replicas, rng)
    return np.stack([np.asarray(model.sample(n, rng), dtype=bool) for _ in range(replicas)])


# --------------------------------------------------------------------------------------------------
# General Markov chain
# --------------------------------------------------------------------------------------------------


def stationary_distribution(T: np.ndarray) -> np.ndarray:
    """The stationary distribution pi (pi T = pi) of a row-stochastic matrix (unique chains only)."""
    k = T.shape[0]
    # Solve pi (T - I) = 0 with sum(pi) = 1 as a least-squares system: robust for every chain here.
    A = np.vstack([T.T - np.eye(k), np.ones(k)])
    b = np.zeros(k + 1)
    b[-1] = 1.0
    pi, *_ = np.linalg.lstsq(A, b, rcond=None)
    pi = np.clip(pi, 0.0, None)
    return pi / pi.sum()


def _compose_scan(F: np.ndarray) -> np.ndarray:
    """Prefix compositions of per-step maps: ``G[t] = F[t] o F[t-1] o ... o F[0]``.

    ``F[t, s]`` is the next state from state ``s`` at step t. A Hillis-Steele scan needs log2(n)
    vectorised gathers instead of an n-step Python loop (a 2000-packet trace in ~0.3 ms).
    """
    G = F.copy()
    d = 1
    while d < len(G):
        G[d:] = np.take_along_axis(G[d:], G[:-d], axis=1)
        d *= 2
    return G


@dataclass(frozen=True, eq=False)
class MarkovLossModel:
    """A Markov chain over per-packet states; the packet of a state in ``lost_states`` is lost.

    ``transition[i, j]`` = P(state of packet t+1 = j | state of packet t = i). ``initial`` is the
    distribution of the state of packet 0; ``None`` means the stationary distribution.
    """

    transition: np.ndarray
    lost_states: tuple[int, ...]
    initial: np.ndarray | None = None
    state_names: tuple[str, ...] = ()
    description: str = ""

    def __post_init__(self) -> None:
        T = np.asarray(self.transition, dtype=float)
        if T.ndim != 2 or T.shape[0] != T.shape[1]:
            raise ValueError(f"transition must be a square matrix, got shape {T.shape}")
        if (T < -1e-12).any() or not np.allclose(T.sum(axis=1), 1.0, atol=1e-9):
            raise ValueError(f"transition rows must be probabilities summing to 1, "
                             f"got row sums {T.sum(axis=1)}")
        if not self.lost_states or any(not 0 <= s < len(T) for s in self.lost_states):
            raise ValueError(f"lost_states {self.lost_states} must name states 0..{len(T) - 1}")
        object.__setattr__(self, "transition", np.clip(T, 0.0, 1.0))
        if self.initial is not None:
            p0 = np.asarray(self.initial, dtype=float)
            if p0.shape != (len(T),) or not np.isclose(p0.sum(), 1.0):
                raise ValueError(f"initial must be a distribution over {len(T)} states, got {p0}")
            object.__setattr__(self, "initial", p0)

    @property
    def n_states(self) -> int:
        return int(self.transition.shape[0])

    @property
    def stationary(self) -> np.ndarray:
        return stationary_distribution(self.transition)

    @property
    def _lost_mask(self) -> np.ndarray:
        m = np.zeros(self.n_states, dtype=bool)
        m[list(self.lost_states)] = True
        return m

    @property
    def loss_rate(self) -> float:
        """Long-run fraction of lost packets: the stationary mass of the lost states."""
        return float(self.stationary[self._lost_mask].sum())

    def _flow(self, src: np.ndarray, dst: np.ndarray) -> float:
        pi = self.stationary
        return float((pi[src, None] * self.transition[np.ix_(src, dst)]).sum())

    @property
    def mean_loss_run(self) -> float:
        """Mean length of a run of consecutive lost packets: P(lost) / rate of received->lost steps."""
        lost = self._lost_mask
        flow = self._flow(~lost, lost)
        return float("inf") if flow == 0 else self.loss_rate / flow

    @property
    def mean_received_run(self) -> float:
        lost = self._lost_mask
        flow = self._flow(lost, ~lost)
        return float("inf") if flow == 0 else (1.0 - self.loss_rate) / flow

    def sample_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """The state of each of n packets (int8)."""
        if n <= 0:
            return np.zeros(0, dtype=np.int8)
        p0 = self.stationary if self.initial is None else self.initial
        x0 = int(np.searchsorted(np.cumsum(p0)[:-1], rng.random(), side="right"))
        if n == 1:
            return np.array([x0], dtype=np.int8)
        # F[t, s]: next state from s given packet t+1's uniform draw (inverse-CDF on each row).
        cuts = np.cumsum(self.transition, axis=1)[:, :-1]  # (k, k-1)
        u = rng.random(n - 1)
        F = (u[:, None, None] >= cuts[None, :, :]).sum(axis=2).astype(np.int8)
        G = _compose_scan(F)
        states = np.empty(n, dtype=np.int8)
        states[0] = x0
        states[1:] = G[:, x0]
        return states

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self._lost_mask[self.sample_states(n, rng)]

    def sample_batch(self, n: int, replicas: int, rng: np.random.Generator) -> np.ndarray:
        """(replicas, n) independent traces; a time loop vectorised over replicas.

        Faster than ``replicas`` calls of ``sample`` when there are many replicas: a uniform draw u
        selects one of at most k * (k - 1) + 1 distinct step maps (the intervals between the rows'
        cumulative thresholds), so each step is a single table lookup for all replicas at once.
        """
        cuts = np.cumsum(self.transition, axis=1)[:, :-1]
        points = np.unique(np.concatenate([cuts.ravel(), [0.0]]))
        probe = np.concatenate([(points[:-1] + points[1:]) / 2, [(points[-1] + 1.0) / 2]])
        table = (probe[:, None, None] >= cuts[None]).sum(axis=2)  # (maps, k): next state per map
        p0 = self.stationary if self.initial is None else self.initial
        states = np.empty((n, replicas), dtype=np.int8)
        if n == 0:
            return states.T.astype(bool)
        s = np.searchsorted(np.cumsum(p0)[:-1], rng.random(replicas), side="right")
        states[0] = s
        step_map = np.searchsorted(points, rng.random((n - 1, replicas)), side="right") - 1
        for t in range(n - 1):
            s = table[step_map[t], s]
            states[t + 1] = s
        return self._lost_mask[states.T]


# --------------------------------------------------------------------------------------------------
# Two-period (gap / burst) hidden chain
# --------------------------------------------------------------------------------------------------

GAP, BURST = 0, 1


@dataclass(frozen=True)
class PeriodLossModel:
    """A hidden gap/burst period chain with geometric period lengths and per-period loss probability.

    Per-packet semantics: the period of packet t+1 is the period of packet t, except that it switches
    with probability ``p_gap_to_burst`` (from a gap) or ``p_burst_to_gap`` (from a burst); the fate of
    packet t is then drawn independently with the loss probability of packet t's period. A period
    therefore lasts Geometric(p_leave) packets (mean 1 / p_leave, at least 1).

    ``start``: ``"stationary"`` (the period of packet 0 is drawn from the stationary distribution) or
    ``"gap"`` (packet 0 is in a gap period, as netem's Gilbert-Elliott starts in its good state).
    """

    p_gap_to_burst: float
    p_burst_to_gap: float
    loss_in_gap: float
    loss_in_burst: float
    start: str = "stationary"
    description: str = ""

    def __post_init__(self) -> None:
        for name in ("p_gap_to_burst", "p_burst_to_gap", "loss_in_gap", "loss_in_burst"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")
        if self.start not in ("stationary", "gap"):
            raise ValueError(f"start must be 'stationary' or 'gap', got {self.start!r}")
        if self.start == "stationary" and self.p_gap_to_burst + self.p_burst_to_gap == 0:
            raise ValueError("a chain that never switches period has no stationary distribution; "
                             "use start='gap'")

    @property
    def burst_fraction(self) -> float:
        """Stationary probability of being in a burst period."""
        a, b = self.p_gap_to_burst, self.p_burst_to_gap
        if a + b == 0:
            return 0.0  # never leaves the gap it starts in
        return a / (a + b)

    @property
    def loss_rate(self) -> float:
        pb = self.burst_fraction
        return pb * self.loss_in_burst + (1.0 - pb) * self.loss_in_gap

    def to_markov(self) -> MarkovLossModel:
        """The same process as a 4-state chain S1..S4 (0-based indices 0..3).

        S1 received in a gap, S2 received in a burst, S3 lost in a burst, S4 lost in a gap:
        P(S_i -> S_j) = P(period(i) -> period(j)) * P(fate(j) | period(j)).
        """
        a, b = self.p_gap_to_burst, self.p_burst_to_gap
        period = np.array([GAP, BURST, BURST, GAP])
        lost = np.array([False, False, True, True])
        P = np.array([[1 - a, a], [b, 1 - b]])
        loss_p = np.array([self.loss_in_gap, self.loss_in_burst])
        emit = np.where(lost, loss_p[period], 1 - loss_p[period])  # P(fate of state j | its period)
        T = P[period][:, period] * emit[None, :]
        if self.start == "gap":
            initial = np.where(period == GAP, emit, 0.0)
        else:
            pi_p = np.array([1 - self.burst_fraction, self.burst_fraction])
            initial = pi_p[period] * emit
        return MarkovLossModel(T, (2, 3), initial=initial, state_names=STATE_NAMES,
                               description=self.description)

    @property
    def mean_loss_run(self) -> float:
        return self.to_markov().mean_loss_run

    @property
    def mean_received_run(self) -> float:
        return self.to_markov().mean_received_run

    def sample_periods(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """The period (GAP = 0 / BURST = 1) of each of n packets, sampled as geometric period lengths."""
        if n <= 0:
            return np.zeros(0, dtype=np.int8)
        first = GAP
        if self.start == "stationary" and rng.random() < self.burst_fraction:
            first = BURST
        leave = np.array([self.p_gap_to_burst, self.p_burst_to_gap])
        if leave[first] == 0:
            return np.full(n, first, dtype=np.int8)
        if leave[1 - first] == 0:  # absorbing second period: one switch, then stay
            k = min(int(rng.geometric(leave[first])), n)
            out = np.full(n, 1 - first, dtype=np.int8)
            out[:k] = first
            return out
        # Periods alternate first, other, first, ...: draw their lengths in chunks until n is covered.
        # (Geometric is memoryless, so the first period's remaining length is geometric too.)
        mean_cycle = 1 / leave[0] + 1 / leave[1]
        lengths: list[np.ndarray] = []
        total = 0
        n_pairs = int(n / mean_cycle * 1.2) + 8
        while total < n:
            la = rng.geometric(leave[first], n_pairs)
            lb = rng.geometric(leave[1 - first], n_pairs)
            chunk = np.stack([la, lb], axis=1).ravel()
            lengths.append(chunk)
            total += int(chunk.sum())
        runs = np.concatenate(lengths)
        labels = np.tile(np.array([first, 1 - first], dtype=np.int8), len(runs) // 2)
        return np.repeat(labels, runs)[:n]

    def sample_with_periods(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(lost, period) of each of n packets."""
        period = self.sample_periods(n, rng)
        p_loss = np.where(period == BURST, self.loss_in_burst, self.loss_in_gap)
        return rng.random(n) < p_loss, period

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self.sample_with_periods(n, rng)[0]

    def sample_batch(self, n: int, replicas: int, rng: np.random.Generator) -> np.ndarray:
        if replicas == 0:
            return np.zeros((0, n), dtype=bool)
        return np.stack([self.sample(n, rng) for _ in range(replicas)])


STATE_NAMES = ("S1 received in gap", "S2 received in burst", "S3 lost in burst", "S4 lost in gap")


# --------------------------------------------------------------------------------------------------
# Bernoulli
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BernoulliLoss:
    """Independent losses with probability ``p``.

    ``correlation`` > 0 reproduces netem's ``loss random P CORR``: netem compares P with a "correlated"
    uniform u_t = (1 - rho) v_t + rho u_{t-1} (get_crandom, rho = (CORR * UINT32_MAX + 1) / 2**32). Its
    loss rate then is no longer exactly P (a known netem property); ``loss_rate`` reports P.
    ``netem_exact``: apply netem's ``loss >= rnd`` on 32-bit integers, i.e. P = (u32(p) + 1) / 2**32.
    """

    p: float
    correlation: float = 0.0
    netem_exact: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.p <= 1.0:
            raise ValueError(f"loss probability must be in [0, 1], got {self.p}")
        if not 0.0 <= self.correlation <= 1.0:
            raise ValueError(f"loss correlation must be in [0, 1], got {self.correlation}")

    @property
    def _p_eff(self) -> float:
        if not self.netem_exact:
            return self.p
        a = u32(self.p)
        return 0.0 if a == 0 else min((a + 1) / _TWO32, 1.0)

    @property
    def loss_rate(self) -> float:
        return self._p_eff

    @property
    def mean_loss_run(self) -> float:
        p = self._p_eff
        return float("inf") if p >= 1 else 1.0 / (1.0 - p)

    @property
    def mean_received_run(self) -> float:
        p = self._p_eff
        return float("inf") if p <= 0 else 1.0 / p

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        v = rng.random(n)
        if self.correlation > 0:
            rho = (u32(self.correlation) + 1) / _TWO32
            last = rng.random()
            v, _ = lfilter([1 - rho], [1, -rho], v, zi=[rho * last])
        return v < self._p_eff

    def sample_batch(self, n: int, replicas: int, rng: np.random.Generator) -> np.ndarray:
        if replicas == 0:
            return np.zeros((0, n), dtype=bool)
        return np.stack([self.sample(n, rng) for _ in range(replicas)])
