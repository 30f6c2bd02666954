"""The channel: loss model + delay + playout deadline, and ``transmit(trial, condition, seed)``.

Timing: packet t (sequence number t) is sent at t · Δt (Δt = 1 / the trial's rate; JIGSAWS: 1/30 s). It
arrives at send + delay unless the loss model drops it. With a playout deadline D the receiver uses packet
t at its tick, t · Δt + D; a packet that arrives later counts as lost ("late"). Without a deadline
(``deadline_s=None``, the default) only the loss model loses packets. Reordering needs no special
handling: the receiver indexes packets by sequence number, so a packet overtaken by a later one is simply
used at its own tick.

The protocol's presets c1..c6, b1..b3 are loss-only (no delay, no deadline), exactly as PROTOCOL.md
writes them; their latency and jitter feature columns are therefore zero.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import lfilter

from tipcast.kinematics.schema import FRAME_RATE_HZ, ticks
from tipcast.kinematics.trial import Trial
from tipcast.network.conditions import CONDITIONS, BurstGapConfig, study_matrix
from tipcast.network.delay import DelayConfig
from tipcast.network.loss import LossModel
from tipcast.network.stream import FEATURE_NAMES, ReceivedStream, trace_rng
from tipcast.network.tc import parse_tc

#: JIGSAWS' packet interval (one packet per 30 Hz frame); ``transmit`` uses the trial's own rate
PACKET_INTERVAL_S = 1.0 / FRAME_RATE_HZ
#: Time constant of the running loss-rate feature (s); ``loss_rate_window`` gives it in packets at a rate
LOSS_RATE_TAU_S = 1.0
#: the same in packets at 30 Hz
LOSS_RATE_WINDOW = 30


def loss_rate_window(rate_hz: float = FRAME_RATE_HZ) -> int:
    """The running loss rate's time constant in packets at ``rate_hz`` (``LOSS_RATE_TAU_S``: 30 at 30 Hz)."""
    return ticks(LOSS_RATE_TAU_S, rate_hz, minimum=1)


@dataclass(frozen=True)
class ChannelConfig:
    """A loss model, an optional delay model and an optional playout deadline (seconds).

    ``name`` identifies the configuration in trace seeds: two configs with the same name get the same
    random streams, so give distinct configs distinct names (``resolve_condition`` does).
    """

    loss: LossModel | None = None
    delay: DelayConfig | None = None
    deadline_s: float | None = None
    name: str = ""
    warning: str = ""  # shown by the CLI (e.g. the study matrix's fixed 50 % loss)
    #: a preset read in time (``"c3@time"``): its burst and gap lengths are durations at the protocol's
    #: 30 Hz (packets / 30 s), so at another rate each period holds rate / 30 times as many packets.
    #: ``loss`` is then the preset at 30 Hz, and ``loss_at(rate)`` the one a trial at that rate meets.
    in_time: BurstGapConfig | None = None

    def __post_init__(self) -> None:
        if self.deadline_s is not None and self.deadline_s < 0:
            raise ValueError(f"deadline must be >= 0 s, got {self.deadline_s}")

    @property
    def loss_rate(self) -> float:
        """The loss model's analytic loss rate (late packets from a deadline are not included)."""
        return 0.0 if self.loss is None else float(self.loss.loss_rate)

    @property
    def key(self) -> str:
        return self.name or repr(self)

    def _at_30(self) -> ChannelConfig:
        """This config with ``loss`` filled in from ``in_time`` at 30 Hz (what analytic summaries read)."""
        return replace(self, loss=self.loss_at(PACKET_INTERVAL_S))

    def loss_at(self, interval_s: float) -> LossModel | None:
        """The loss model a stream with one packet per ``interval_s`` meets: ``loss``, or for a condition in
        time the preset with its period lengths scaled from packets at 30 Hz to packets at this rate."""
        if self.in_time is None:
            return self.loss
        c, s = self.in_time, PACKET_INTERVAL_S / interval_s
        return BurstGapConfig(c.burst_density, c.gap_density, max(1.0, c.burst_length * s),
                              max(1.0, c.gap_length * s)).model()


def resolve_condition(condition: str | ChannelConfig) -> ChannelConfig:
    """A preset id ("c1".."b3"), ``"matrix PB PG"`` (the study's T), a tc-style string, or a config."""
    if isinstance(condition, ChannelConfig):
        return condition
    if not isinstance(condition, str):
        raise TypeError(f"condition must be a preset id, a netem string or a ChannelConfig, "
                        f"got {condition!r}")
    text = condition.strip()
    if text in CONDITIONS:
        return ChannelConfig(loss=CONDITIONS[text].model(), name=text)
    if text.endswith(TIME_SUFFIX) and text[:-len(TIME_SUFFIX)] in CONDITIONS:
        preset = CONDITIONS[text[:-len(TIME_SUFFIX)]]
        return ChannelConfig(loss=preset.model(), name=text, in_time=preset)
    words = text.split()
    if words and words[0] == "burstgap":
        return ChannelConfig(loss=None, name=text, in_time=_burstgap_in_ms(condition, words[1:]))._at_30()
    if words and words[0] == "matrix":
        if len(words) != 3:
            raise ValueError(f"condition {condition!r}: expected 'matrix P_B P_G' (two probabilities)")
        try:
            pb, pg = float(words[1]), float(words[2])
        except ValueError:
            raise ValueError(f"condition {condition!r}: P_B and P_G must be numbers in (0, 1]") from None
        return ChannelConfig(loss=study_matrix(pb, pg), name=text, warning=STUDY_MATRIX_WARNING)
    if not words or words[0] not in ("loss", "drop", "delay", "netem", "deadline", "distribution"):
        raise ValueError(f"unknown condition {condition!r}: expected one of {', '.join(CONDITIONS)} (per "
                         f"packet; add {TIME_SUFFIX} for its lengths in time, e.g. c3{TIME_SUFFIX}), "
                         "'matrix P_B P_G', or a netem string such as 'loss state 5% 30% 10% 20% 1%'")
    spec = parse_tc(text)
    return ChannelConfig(loss=spec.loss, delay=spec.delay, deadline_s=spec.deadline_s, name=text)


#: ``"c3@time"``: the preset's burst and gap lengths read as durations (PROTOCOL.md v3), not packets
TIME_SUFFIX = "@time"

def _burstgap_in_ms(condition: str, args: list[str]) -> BurstGapConfig:
    """``burstgap BD GD BURSTms GAPms``: the protocol's four numbers with the lengths as durations."""
    usage = f"condition {condition!r}: expected 'burstgap BURST_DENSITY GAP_DENSITY BURST_MS GAP_MS', " \
            "e.g. 'burstgap 0.5 0.85 200ms 200ms'"
    if len(args) != 4 or not all(a.endswith("ms") for a in args[2:]):
        raise ValueError(usage)
    try:
        bd, gd, b_ms, g_ms = float(args[0]), float(args[1]), float(args[2][:-2]), float(args[3][:-2])
    except ValueError:
        raise ValueError(usage) from None
    if not (b_ms >= 1e3 * PACKET_INTERVAL_S and g_ms >= 1e3 * PACKET_INTERVAL_S):
        raise ValueError(f"condition {condition!r}: burst and gap durations must be >= one 30 Hz packet "
                         f"({1e3 * PACKET_INTERVAL_S:.2f} ms)")
    return BurstGapConfig(bd, gd, b_ms / 1e3 / PACKET_INTERVAL_S, g_ms / 1e3 / PACKET_INTERVAL_S)


STUDY_MATRIX_WARNING = ("the study's verbatim matrix T(P_B, P_G) is a cycle S1->S2->S3->S4->S1 whose "
                        "stationary loss rate is exactly 50 % for every (P_B, P_G)")


@dataclass(frozen=True)
class ChannelTrace:
    """One channel realisation for n packets."""

    lost: np.ndarray       # (n,) bool: dropped by the loss model
    send_s: np.ndarray     # (n,) send times, t · Δt
    arrival_s: np.ndarray  # (n,) arrival times (nan where lost)
    received: np.ndarray   # (n,) bool: arrived and not late
    deadline_s: float | None

    @property
    def late(self) -> np.ndarray:
        return ~self.lost & ~self.received

    @property
    def delay_s(self) -> np.ndarray:
        return self.arrival_s - self.send_s


def _simulate(cfg: ChannelConfig, n: int, rng: np.random.Generator,
              interval_s: float = PACKET_INTERVAL_S) -> ChannelTrace:
    # Loss first, then delay: adding a delay to a condition leaves its loss pattern unchanged.
    loss = cfg.loss_at(interval_s)
    lost = np.zeros(n, dtype=bool) if loss is None else np.asarray(loss.sample(n, rng), dtype=bool)
    send = np.arange(n) * interval_s  # one packet per tick, at the trial's rate
    delay = np.zeros(n) if cfg.delay is None else cfg.delay.sample(n, rng)
    arrival = np.where(lost, np.nan, send + delay)
    received = ~lost
    if cfg.deadline_s is not None:
        received &= delay <= cfg.deadline_s
    return ChannelTrace(lost=lost, send_s=send, arrival_s=arrival, received=received,
                        deadline_s=cfg.deadline_s)


def simulate_trace(condition: str | ChannelConfig, n: int, seed: int, name: str = "trace") -> ChannelTrace:
    """A channel trace of n packets, reproducible from (condition, name, seed).

    ``transmit(trial, condition, seed)`` uses exactly ``simulate_trace(condition, len(trial), seed,
    trial.name)``.
    """
    if n < 0:
        raise ValueError(f"number of packets must be >= 0, got {n}")
    cfg = resolve_condition(condition)
    return _simulate(cfg, n, trace_rng(cfg.key, name, seed))


def network_features(trace: ChannelTrace, rate_hz: float = FRAME_RATE_HZ) -> np.ndarray:
    """(n, 3) per-tick features ``FEATURE_NAMES``, causal: row t uses packets with sequence number <= t;
    one packet per tick at ``rate_hz``.

    - ``loss_rate``: exponentially weighted mean of "packet k not available at its tick" over k <= t,
      weight (1 - 1/W)^(t - k) (time constant 1 s: W = ``loss_rate_window(rate_hz)``, 30 at 30 Hz),
      normalised by the weights' sum so the first ticks are a plain running mean. Packet k's fate is
      known at tick k (arrived by then, or not: lost/late).
    - ``latency_s``: delay (arrival - send) of the newest received packet k <= t; 0 before the first.
    - ``jitter_s``: RFC 3550 interarrival jitter J += (|D| - J) / 16 over the received packets k <= t,
      taken in sequence order (the same as arrival order unless packets were reordered; sequence order
      keeps tick t from depending on packets > t); 0 until two packets have arrived.
    """
    n = len(trace.received)
    feats = np.zeros((n, len(FEATURE_NAMES)))
    if n == 0:
        return feats
    missing = (~trace.received).astype(float)
    alpha = 1.0 / loss_rate_window(rate_hz)
    num = lfilter([alpha], [1.0, alpha - 1.0], missing)
    den = 1.0 - (1.0 - alpha) ** np.arange(1, n + 1)
    feats[:, 0] = num / den

    idx = np.flatnonzero(trace.received)
    if len(idx):
        delay = trace.arrival_s[idx] - trace.send_s[idx]
        # For every tick, the position (in idx) of the newest received packet <= t; -1 before the first.
        pos = np.searchsorted(idx, np.arange(n), side="right") - 1
        has = pos >= 0
        feats[has, 1] = delay[pos[has]]
        if len(idx) >= 2:
            d = np.abs(np.diff(delay))  # |D(i-1, i)| = |(R_i - R_{i-1}) - (S_i - S_{i-1})|
            J = lfilter([1 / 16], [1.0, -15 / 16], d)  # J_i = J_{i-1} + (|D_i| - J_{i-1}) / 16, J_0 = 0
            J = np.concatenate([[0.0], J])
            feats[has, 2] = J[pos[has]]
    return feats


def transmit(trial: Trial, condition: str | ChannelConfig, seed: int) -> ReceivedStream:
    """Send ``trial`` through one realisation of ``condition``; reproducible from (condition, trial, seed)."""
    cfg = resolve_condition(condition)
    trace = _simulate(cfg, len(trial), trace_rng(cfg.key, trial.name, seed), 1.0 / trial.rate_hz)
    return ReceivedStream(trial=trial, received=trace.received,
                          features=network_features(trace, trial.rate_hz), condition=cfg.key, seed=seed)
