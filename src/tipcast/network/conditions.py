"""Named loss conditions: the study's matrix, netem's two models, and the protocol's burst/gap presets.

Each is a constructor for one of the models in ``tipcast.network.loss`` (moved here from loss.py so that
each module stays short; the numbers are unchanged):
- ``study_matrix(P_B, P_G)``: the study's verbatim 4-state matrix (a ``MarkovLossModel``);
- ``netem_4state`` / ``netem_gemodel``: netem's ``loss state`` and ``loss gemodel`` with netem's
  per-packet semantics and 32-bit probabilities;
- ``BurstGapConfig`` and ``CONDITIONS``: PROTOCOL.md's reading of (burst density, gap density, burst
  length, gap length) as a ``PeriodLossModel``, and the presets c1..c6, b1..b3.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from tipcast.network.loss import STATE_NAMES, MarkovLossModel, PeriodLossModel, netem_prob

# --------------------------------------------------------------------------------------------------
# Named constructors
# --------------------------------------------------------------------------------------------------


def study_matrix(p_b: float, p_g: float) -> MarkovLossModel:
    """The study's verbatim 4-state matrix T(P_B, P_G), in our reading (we do not have the paper's text).

    As printed, T is a cycle S1 -> S2 -> S3 -> S4 -> S1: S1 stays with 1 - P_B and moves to S2 with P_B;
    S2 stays with 1 - P_G, moves to S3 with P_G; S3 stays with 1 - P_B, moves to S4 with P_B; S4 stays
    with 1 - P_G, moves to S1 with P_G. Lost states are S3 and S4.

    WARNING: its stationary loss rate is exactly 50 % for every (P_B, P_G): the mean time spent in
    S1 + S2 (1/P_B + 1/P_G) equals the mean time in S3 + S4. Only the burstiness changes with P_B, P_G.
    """
    for name, v in (("P_B", p_b), ("P_G", p_g)):
        if not 0.0 < v <= 1.0:
            raise ValueError(f"{name} must be in (0, 1], got {v}")
    T = np.array([
        [1 - p_b, p_b, 0, 0],
        [0, 1 - p_g, p_g, 0],
        [0, 0, 1 - p_b, p_b],
        [p_g, 0, 0, 1 - p_g],
    ])
    return MarkovLossModel(T, (2, 3), state_names=STATE_NAMES,
                           description=f"study matrix T(P_B={p_b:g}, P_G={p_g:g}) [loss rate always 50 %]")


def netem_4state(p13: float, p31: float, p32: float, p23: float, p14: float) -> MarkovLossModel:
    """netem's 4-state (GI) loss model ``loss state p13 p31 p32 p23 p14`` with netem's per-packet semantics.

    sch_netem.c ``loss_4state()``: one uniform u32 draw per packet moves the chain, and the packet is
    lost iff the state it moves INTO is 3 (lost in burst) or 4 (isolated loss in gap):
      state 1: rnd < p14 -> 4 (lost); else rnd < p14 + p13 -> 3 (lost); else stay 1
               (a single draw against cumulative thresholds: p14 is checked first);
      state 2: rnd < p23 -> 3 (lost); else stay 2;
      state 3: rnd < p32 -> 2; else rnd < p32 + p31 -> 1; else stay 3 (lost);
      state 4: always -> 1 (netem has no p41; the next packet is received).
    The chain starts in state 1 before the first packet. Probabilities are 32-bit (``netem_prob``).
    Ignored: netem's strict comparisons (``a4 < rnd``) leave two u32 values (p = 2**-31) per draw that
    change nothing, and cumulative sums over 100 % wrap around in u32 in the kernel; we reject those.
    """
    q13, q31, q32, q23, q14 = (netem_prob(p) for p in (p13, p31, p32, p23, p14))
    for name, v in (("p13", p13), ("p31", p31), ("p32", p32), ("p23", p23), ("p14", p14)):
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"loss state {name} must be in [0 %, 100 %], got {v * 100:g} %")
    if q13 + q14 > 1.0 + 1e-12:
        raise ValueError(f"loss state: p13 + p14 = {(p13 + p14) * 100:g} % > 100 % (netem would wrap in u32)")
    if q31 + q32 > 1.0 + 1e-12:
        raise ValueError(f"loss state: p31 + p32 = {(p31 + p32) * 100:g} % > 100 % (netem would wrap in u32)")
    T = np.array([
        [1 - q13 - q14, 0, q13, q14],
        [0, 1 - q23, q23, 0],
        [q31, q32, 1 - q31 - q32, 0],
        [1, 0, 0, 0],
    ])
    T = np.clip(T, 0.0, 1.0)
    T /= T.sum(axis=1, keepdims=True)
    return MarkovLossModel(T, (2, 3), initial=T[0].copy(), state_names=(
        "1 TX in gap", "2 TX in burst", "3 lost in burst", "4 lost in gap"),
        description=f"netem loss state p13={p13:.4%} p31={p31:.4%} p32={p32:.4%} p23={p23:.4%} p14={p14:.4%}")


def netem_gemodel(p: float, r: float, one_minus_h: float, one_minus_k: float) -> PeriodLossModel:
    """netem's Gilbert-Elliott model ``loss gemodel p r 1-h 1-k`` with netem's per-packet semantics.

    sch_netem.c ``loss_gilb_ell()``, per packet, in the current state: Good: rnd < p -> Bad; then a
    second draw: lost if rnd < 1-k. Bad: rnd < r -> Good; then lost if rnd > h. So the packet's fate is
    drawn with the loss probability of the state it was in BEFORE the transition (unlike loss_4state).
    tc sends h = UINT32_MAX - u32(1-h); the chain starts Good. With netem's 32-bit arithmetic:
    P(loss | Bad) = (UINT32_MAX - h) / 2**32 = u32(1-h) / 2**32.
    """
    for name, v in (("p", p), ("r", r), ("1-h", one_minus_h), ("1-k", one_minus_k)):
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"loss gemodel {name} must be in [0 %, 100 %], got {v * 100:g} %")
    return PeriodLossModel(
        p_gap_to_burst=netem_prob(p), p_burst_to_gap=netem_prob(r),
        loss_in_gap=netem_prob(one_minus_k), loss_in_burst=netem_prob(one_minus_h), start="gap",
        description=f"netem loss gemodel p={p:.4%} r={r:.4%} 1-h={one_minus_h:.4%} 1-k={one_minus_k:.4%}")


# --------------------------------------------------------------------------------------------------
# The protocol's burst/gap reading and its presets
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BurstGapConfig:
    """The protocol's reading of (burst density, gap density, burst length, gap length).

    A burst period lasts on average ``burst_length`` packets (geometric) and loses each packet with
    probability ``burst_density``; a gap period lasts on average ``gap_length`` packets and RECEIVES each
    packet with probability ``gap_density``. States S1 received-in-gap, S2 received-in-burst,
    S3 lost-in-burst, S4 lost-in-gap. Per packet: the period switches with probability 1 / (mean length
    of the current period), then the packet's fate is drawn in the (possibly new) period. Packet 0's
    period is drawn from the stationary distribution.

    Note: RFC 3611's "gap density" is the LOSS fraction in gaps, i.e. 1 - our ``gap_density``.
    """

    burst_density: float
    gap_density: float
    burst_length: float
    gap_length: float
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        for k in ("burst_density", "gap_density"):
            if not 0.0 <= getattr(self, k) <= 1.0:
                raise ValueError(f"{k} must be in [0, 1], got {getattr(self, k)}")
        for k in ("burst_length", "gap_length"):
            if getattr(self, k) < 1.0:
                raise ValueError(f"{k} is a mean period length in packets and must be >= 1, "
                                 f"got {getattr(self, k)}")

    def model(self) -> PeriodLossModel:
        return PeriodLossModel(
            p_gap_to_burst=1.0 / self.gap_length, p_burst_to_gap=1.0 / self.burst_length,
            loss_in_gap=1.0 - self.gap_density, loss_in_burst=self.burst_density,
            description=str(self))

    @property
    def loss_rate(self) -> float:
        """pi_burst * burst_density + pi_gap * (1 - gap_density), pi_burst = L_b / (L_b + L_g)."""
        return self.model().loss_rate

    @property
    def mean_loss_run(self) -> float:
        return self.model().mean_loss_run

    def __str__(self) -> str:
        return (f"{self.name + ': ' if self.name else ''}burst density {self.burst_density:g}, gap density "
                f"{self.gap_density:g}, burst length {self.burst_length:g}, gap length {self.gap_length:g}")


def _preset(name: str, bd: float, gd: float, bl: float, gl: float) -> tuple[str, BurstGapConfig]:
    return name, BurstGapConfig(bd, gd, bl, gl, name=name)


#: The protocol's conditions (PROTOCOL.md, "The stream and the loss"), in order.
CONDITIONS: OrderedDict[str, BurstGapConfig] = OrderedDict([
    _preset("c1", 0.3, 0.95, 4, 8),
    _preset("c2", 0.4, 0.90, 5, 7),
    _preset("c3", 0.5, 0.85, 6, 6),
    _preset("c4", 0.6, 0.80, 8, 5),
    _preset("c5", 0.7, 0.75, 10, 4),
    _preset("c6", 0.8, 0.70, 12, 3),
    _preset("b1", 1.0, 0.99, 10, 60),
    _preset("b2", 1.0, 0.99, 20, 80),
    _preset("b3", 1.0, 0.99, 30, 90),
])
