"""Network channel: loss models, delay and jitter, playout deadline, network features, RFC estimators."""

from tipcast.network.channel import (
    PACKET_INTERVAL_S,
    STUDY_MATRIX_WARNING,
    ChannelConfig,
    ChannelTrace,
    network_features,
    resolve_condition,
    simulate_trace,
    transmit,
)
from tipcast.network.conditions import CONDITIONS, BurstGapConfig, netem_4state, netem_gemodel, study_matrix
from tipcast.network.delay import DelayConfig
from tipcast.network.loss import BernoulliLoss, LossModel, MarkovLossModel, PeriodLossModel
from tipcast.network.metrics import (
    BurstGapMetrics,
    rfc3550_jitter,
    rfc3611_burst_gap,
    summarize_trace,
    trace_statistics,
)
from tipcast.network.stream import FEATURE_NAMES, ReceivedStream, trace_rng, trace_seed
from tipcast.network.tc import TcParseError, parse_tc

__all__ = [
    "CONDITIONS", "FEATURE_NAMES", "PACKET_INTERVAL_S", "STUDY_MATRIX_WARNING",
    "BernoulliLoss", "BurstGapConfig", "BurstGapMetrics", "ChannelConfig", "ChannelTrace", "DelayConfig",
    "LossModel",
    "MarkovLossModel", "PeriodLossModel", "ReceivedStream", "TcParseError",
    "netem_4state", "netem_gemodel", "network_features", "parse_tc", "resolve_condition", "rfc3550_jitter",
    "rfc3611_burst_gap", "simulate_trace", "study_matrix", "summarize_trace", "trace_rng", "trace_seed",
    "trace_statistics", "transmit",
]
