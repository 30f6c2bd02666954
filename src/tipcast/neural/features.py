"""Per-tick input channels and forecast windows for the neural estimators (see notes NEURAL.md).

A neural estimator forecasts at every received packet s: it sees the L ticks ending at s and predicts the
next H positions as a *correction* on top of a damped-velocity prior. This module is the single place that
turns a received stream into those numbers, for training (many windows at once) and for the estimator
(one window per received tick, from a ring buffer) — both call :func:`assemble`, so they cannot drift.

Channels per tick (``FeatureConfig.channel_names``), all normalised with training-set statistics:

- ``rel_*`` (6): PSM position relative to the anchor p_s, divided by ``pos_scale``; 0 on lost ticks;
- ``vel_*`` (6): PSM linear velocity, standardised; 0 on lost ticks;
- ``mask``: 1 received / 0 lost (and 0 on the padding before a stream starts);
- ``fsl``: frames since the last received packet, log1p(k) / log1p(32) (bursts of 100 frames stay O(1));
- ``index``: time relative to the anchor, (j - s) / L (0 at s, negative in the encoder, k/L on the horizon);
- ``mrel_*``, ``mvel_*`` (6 + 6, switchable): both MASTER (MTM) arms' positions relative to the master's
  own anchor position at s, over ``mpos_scale``, and their linear velocities, standardised; 0 on lost ticks.
  Every packet carries all 76 values, and the surgeon's hands lead the patient-side arms, so the master
  motion up to s says where the PSM goes next (a ridge regression on a few master/PSM differences beats
  velocity extrapolation by ~15 % on user C). All 12 master channels go in unpaired: on the real data PSM
  left follows master RIGHT (and the frames differ by a rotation), the synthetic generator pairs same-side,
  so the model has to learn the map;
- ``pdiff_*``, ``mdiff_*`` (6 + 6, switchable): 1-step position differences p_t - p_{t-1} of the PSM and of
  the master arms, each over its training 1-step RMS; 0 when tick t or t-1 is lost. The rel channels are
  scaled by the spread over a whole window, so the few-frame motion that predicts the next ticks best (a
  ridge regression on 4 such differences beats velocity extrapolation by ~15 %) reaches them tiny; these
  channels carry it at O(1);
- ``loss_rate, latency, jitter`` (3, switchable): the stream's causal network features, standardised
  (always the last channels).

The position-error channel ``err`` (6) feeds M_pos: on a received tick t, the prior's actual error at t
from the previous received packet, (prior - p_t) / sigma; on a lost tick sqrt(k) (the prior's growing
uncertainty sigma·sqrt(k) in units of sigma); 0 where nothing was received yet. sigma = training RMS of the
1-step prior residual, per axis.

Padding: a window that starts before tick 0 is filled with all-zero rows (mask 0 and fsl 0 tell padding
apart from lost ticks, which have fsl >= 1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import cached_property

import numpy as np
from pydantic import ConfigDict, Field, model_validator

from tipcast.kinematics.schema import SCHEMA
from tipcast.models.params import Params, validated
from tipcast.network.stream import ReceivedStream, last_received_index
from tipcast.neural.prior import DampedPrior

N_OUT = 6
FSL_SCALE = math.log1p(32.0)
_AXES = ("lx", "ly", "lz", "rx", "ry", "rz")


#: feature switches added after the first checkpoints: absent from a stored config means off
CHECKPOINT_SWITCHES = ("master_features", "diff_features", "anchor_velocity_placeholders")


class FeatureConfig(Params):
    """Window geometry and which channels the model sees (frozen: hashable, read on the per-tick path)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    seq_len: int = Field(48, ge=1)  # L: encoder ticks ending at the anchor s
    label_len: int = Field(16, ge=0)  # decoder start tokens (the last label_len encoder ticks)
    horizon: int = Field(32, ge=1)  # H: ticks s+1..s+H forecast in one pass
    network_features: bool = True
    master_features: bool = True  # the master arms' channels (checkpoints without this key: False)
    #: decoder placeholders also carry the velocities at the anchor s (PSM, and master if on): the forecast
    #: of step k is mostly v_s times a function of k, so each horizon token gets v_s next to its k
    anchor_velocity_placeholders: bool = False
    #: 1-step PSM and master position differences, over their training 1-step RMS (checkpoints without
    #: this key: False)
    diff_features: bool = False

    @model_validator(mode="after")
    def _geometry(self) -> FeatureConfig:
        if self.label_len > self.seq_len:
            raise ValueError(f"bad window geometry: label_len={self.label_len} > seq_len={self.seq_len}")
        return self

    @classmethod
    def from_checkpoint_dict(cls, d: dict | None, source: str = "checkpoint") -> FeatureConfig:
        """The feature config stored in a checkpoint. Checkpoints written before a switch existed were
        trained without that feature, so a missing switch means off there (not the current default)."""
        d = dict(d or {})
        for switch in CHECKPOINT_SWITCHES:
            d.setdefault(switch, False)
        return validated(cls, d, source)

    # cached: the estimator reads c_in / the slices on every tick, and the config is frozen
    @cached_property
    def channel_names(self) -> tuple[str, ...]:
        names = tuple(f"rel_{a}" for a in _AXES) + tuple(f"vel_{a}" for a in _AXES) + ("mask", "fsl", "index")
        if self.master_features:
            names += tuple(f"mrel_{a}" for a in _AXES) + tuple(f"mvel_{a}" for a in _AXES)
        if self.diff_features:
            names += tuple(f"pdiff_{a}" for a in _AXES) + tuple(f"mdiff_{a}" for a in _AXES)
        return names + (("loss_rate", "latency", "jitter") if self.network_features else ())

    @property
    def master_slices(self) -> tuple[slice, slice]:
        """Columns of the master rel / vel channels (only meaningful with ``master_features``)."""
        return slice(_BASE, _BASE + 6), slice(_BASE + 6, _BASE + 12)

    @property
    def diff_slice(self) -> slice:
        """Columns of the 12 difference channels, PSM then master (only meaningful with ``diff_features``)."""
        start = _BASE + (12 if self.master_features else 0)
        return slice(start, start + 12)

    @property
    def net_slice(self) -> slice:
        """Columns of the network channels: the last 3 (only meaningful with ``network_features``)."""
        start = _BASE + (12 if self.master_features else 0) + (12 if self.diff_features else 0)
        return slice(start, start + 3)

    @cached_property
    def c_in(self) -> int:
        return len(self.channel_names)

    @property
    def dec_len(self) -> int:
        return self.label_len + self.horizon


# fixed channel offsets; the optional groups follow (``FeatureConfig.master_slices``, ``.net_slice``), the
# network channels last, so a config with both switches off is a prefix of every other layout
REL, VEL, MASK, FSL, INDEX = slice(0, 6), slice(6, 12), 12, 13, 14
_BASE = 15


@dataclass
class FeatureStats:
    """Training-set normalisation, stored in checkpoints as plain lists (JSON / weights_only friendly)."""

    pos_scale: list[float]  # (6,) RMS of p_t - p_s over window lags, m
    vel_mean: list[float]
    vel_std: list[float]
    net_mean: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    net_std: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0])
    err_sigma: list[float] = field(default_factory=lambda: [1e-4] * 6)  # (6,) RMS 1-step prior residual, m
    target_scale: list[list[float]] = field(default_factory=list)  # (H, 6) RMS prior residual at step k, m
    # master arms (defaults = identity, what a checkpoint from before the master channels implies)
    mpos_scale: list[float] = field(default_factory=lambda: [1.0] * 6)  # like pos_scale, master positions
    mvel_mean: list[float] = field(default_factory=lambda: [0.0] * 6)
    mvel_std: list[float] = field(default_factory=lambda: [1.0] * 6)
    # 1-step position differences (defaults = identity, for checkpoints from before the diff channels)
    pdiff_scale: list[float] = field(default_factory=lambda: [1.0] * 6)  # (6,) RMS of p_t - p_{t-1}, m
    mdiff_scale: list[float] = field(default_factory=lambda: [1.0] * 6)  # (6,) same for the master arms

    def to_dict(self) -> dict[str, list]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> FeatureStats:
        return cls(**{k: [list(map(float, r)) if isinstance(r, list | tuple) else float(r) for r in v]
                      for k, v in d.items()})

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v, dtype=float) for k, v in asdict(self).items()}


#: Smallest spread the network channels are divided by (loss rate, latency s, jitter s). The presets
#: c1..b3 are loss-only, so the training latency/jitter are all zero and their measured std is ~0; without
#: a floor, the ~0.3 ms of a live loopback link would reach the model as hundreds of standard deviations.
#: Applied where the stats are used, so checkpoints saved before the floor existed get it too (offline
#: results are unchanged: there the latency/jitter channels are zero).
NET_STD_FLOOR = np.array([0.05, 0.010, 0.010])


def _floor(x: np.ndarray, eps: float) -> np.ndarray:
    return np.maximum(np.asarray(x, dtype=float), eps)


def compute_stats(trials_or_streams: Sequence, prior: DampedPrior, cfg: FeatureConfig,
                  streams: Sequence[ReceivedStream] = ()) -> FeatureStats:
    """Normalisation from the training trials' ground truth (independent of any loss trace, so it is
    reproducible) plus the network features of ``streams`` (training streams) when given."""
    trials = [getattr(t, "trial", t) for t in trials_or_streams]
    pos = [t.frames[:, SCHEMA.psm_position] for t in trials]
    vel = [t.frames[:, SCHEMA.psm_velocity] for t in trials]
    L, H = cfg.seq_len, cfg.horizon
    pos_scale = _lag_rms(pos, L)
    v_all = np.concatenate(vel)
    mv_all = np.concatenate([t.frames[:, SCHEMA.master_velocity] for t in trials])
    # 1-step prior residual and residual at each horizon step k (from every tick as anchor)
    b = prior.basis(np.arange(1, H + 1))
    res_sq = np.zeros((H, N_OUT))
    res_n = np.zeros(H)
    for p, v in zip(pos, vel, strict=True):
        for k in range(1, min(H, len(p) - 1) + 1):
            r = p[k:] - (p[:-k] + b[k - 1] * v[:-k])
            res_sq[k - 1] += (r * r).sum(0)
            res_n[k - 1] += len(r)
    target_scale = np.sqrt(res_sq / np.maximum(res_n, 1)[:, None])
    # steps k no trial is long enough for: carry the last known scale forward
    for k in range(1, H):
        if res_n[k] == 0:
            target_scale[k] = target_scale[k - 1]
    if streams:
        f = np.concatenate([s.features for s in streams])
        net_mean, net_std = f.mean(0), _floor(f.std(0), 1e-6)
    else:
        net_mean, net_std = np.zeros(3), np.ones(3)
    return FeatureStats(
        pos_scale=_floor(pos_scale, 1e-6).tolist(),
        vel_mean=v_all.mean(0).tolist(),
        vel_std=_floor(v_all.std(0), 1e-6).tolist(),
        net_mean=np.asarray(net_mean).tolist(),
        net_std=np.asarray(net_std).tolist(),
        err_sigma=_floor(target_scale[0], 1e-7).tolist(),
        target_scale=_floor(target_scale, 1e-7).tolist(),
        mpos_scale=_floor(_lag_rms([t.frames[:, SCHEMA.master_position] for t in trials], L), 1e-6).tolist(),
        mvel_mean=mv_all.mean(0).tolist(),
        mvel_std=_floor(mv_all.std(0), 1e-6).tolist(),
        pdiff_scale=_floor(_lag_rms(pos, 2), 1e-7).tolist(),
        mdiff_scale=_floor(_lag_rms([t.frames[:, SCHEMA.master_position] for t in trials], 2), 1e-7).tolist(),
    )


def _lag_rms(pos: Sequence[np.ndarray], L: int) -> np.ndarray:
    """Per axis RMS of p_t - p_s over lags 1..L-1 (what the rel channels hold), pooled over trials."""
    lags = np.arange(1, L)
    sq = np.zeros(N_OUT)
    n = 0
    for p in pos:
        for j in lags[lags < len(p)]:  # loop over lags, vectorised over ticks
            d = p[j:] - p[:-j]
            sq += (d * d).sum(0)
            n += len(d)
    return np.sqrt(sq / max(n, 1))


# ---------------------------------------------------------------------------------------------------------
# Per-tick rows: one vectorised pass over a whole stream.

#: Width of one stored tick row: rel-ready normalised position (6), vel (6), mask, fsl, net (3), err (6),
#: rel-ready normalised master position (6), master vel (6), normalised 1-step PSM / master differences
#: (6 + 6). The master and difference parts are always stored (cheap), the config decides what the model sees.
ROW = 6 + 6 + 1 + 1 + 3 + 6 + 6 + 6 + 6 + 6
_R_POS, _R_VEL, _R_MASK, _R_FSL = slice(0, 6), slice(6, 12), 12, 13
_R_NET, _R_ERR = slice(14, 17), slice(17, 23)
_R_MPOS, _R_MVEL = slice(23, 29), slice(29, 35)
_R_PDIFF, _R_MDIFF = slice(35, 41), slice(41, 47)


def stream_rows(frames: np.ndarray, received: np.ndarray, net: np.ndarray, prior: DampedPrior,
                stats: FeatureStats) -> np.ndarray:
    """(T, ROW) per-tick rows of one stream, causal (row t uses packets <= t only).

    The position is stored as p_t / pos_scale (masked); a window subtracts its anchor's value.
    """
    st = stats.arrays()
    T = len(received)
    t = np.arange(T)
    last = last_received_index(received)
    m = received.astype(float)
    pos = frames[:, SCHEMA.psm_position]
    vel = frames[:, SCHEMA.psm_velocity]
    rows = np.zeros((T, ROW))
    rows[:, _R_POS] = pos / st["pos_scale"] * m[:, None]
    rows[:, _R_VEL] = (vel - st["vel_mean"]) / st["vel_std"] * m[:, None]
    rows[:, _R_MPOS] = frames[:, SCHEMA.master_position] / st["mpos_scale"] * m[:, None]
    rows[:, _R_MVEL] = (frames[:, SCHEMA.master_velocity] - st["mvel_mean"]) / st["mvel_std"] * m[:, None]
    rows[:, _R_MASK] = m
    # differences need both t and t-1 received (t = 0 has no t-1)
    both = np.zeros(T, bool)
    both[1:] = received[1:] & received[:-1]
    mpos = frames[:, SCHEMA.master_position]
    for col, p, scale in ((_R_PDIFF, pos, st["pdiff_scale"]), (_R_MDIFF, mpos, st["mdiff_scale"])):
        d = np.zeros((T, 6))
        d[1:] = p[1:] - p[:-1]
        rows[:, col] = np.where(both[:, None], d / scale, 0.0)
    fsl = np.where(last >= 0, t - last, t + 1)  # before the first packet: ticks since the stream began
    rows[:, _R_FSL] = np.log1p(fsl) / FSL_SCALE
    rows[:, _R_NET] = (net - st["net_mean"]) / np.maximum(st["net_std"], NET_STD_FLOOR)
    # err: received t with a previous received packet r: (prior from r at k = t - r) - p_t, over sigma
    prev = np.concatenate([[-1], last[:-1]]) if T else last
    has_prev = received & (prev >= 0)
    r = np.maximum(prev, 0)
    pred = pos[r] + prior.basis(t - r)[:, None] * vel[r]
    err = np.where(has_prev[:, None], (pred - pos) / st["err_sigma"], 0.0)
    lost_after = (~received) & (last >= 0)
    err = np.where(lost_after[:, None], np.sqrt(np.maximum(fsl, 0))[:, None], err)
    rows[:, _R_ERR] = err
    return rows


def step_row(frame: np.ndarray | None, net: np.ndarray, state: dict, prior: DampedPrior,
             st: dict[str, np.ndarray], out: np.ndarray) -> None:
    """One tick of :func:`stream_rows`, written into ``out`` (ROW,), updating ``state`` in place.

    ``state``: ``p``/``v`` of the last received packet (None before the first), ``k`` frames since it,
    ``t`` ticks since the stream began; ``m`` (master position of the last received packet) is added here.
    Same formulas as the vectorised version (tests check equality).
    """
    out[:] = 0.0
    state["t"] += 1
    if frame is not None:
        pos, vel = frame[SCHEMA.psm_position], frame[SCHEMA.psm_velocity]
        if state["p"] is not None:
            k = state["k"] + 1
            pred = state["p"] + prior.basis(np.array(k)) * state["v"]
            out[_R_ERR] = (pred - pos) / st["err_sigma"]
        out[_R_POS] = pos / st["pos_scale"]
        out[_R_VEL] = (vel - st["vel_mean"]) / st["vel_std"]
        out[_R_MPOS] = frame[SCHEMA.master_position] / st["mpos_scale"]
        out[_R_MVEL] = (frame[SCHEMA.master_velocity] - st["mvel_mean"]) / st["mvel_std"]
        out[_R_MASK] = 1.0
        mpos = frame[SCHEMA.master_position]
        if state["p"] is not None and state["k"] == 0:  # tick t-1 was received too
            out[_R_PDIFF] = (pos - state["p"]) / st["pdiff_scale"]
            out[_R_MDIFF] = (mpos - state["m"]) / st["mdiff_scale"]
        state["p"], state["v"], state["k"], state["m"] = pos, vel, 0, mpos
        fsl = 0
    elif state["p"] is not None:
        state["k"] += 1
        fsl = state["k"]
        out[_R_ERR] = math.sqrt(fsl)
    else:
        fsl = state["t"]
    out[_R_FSL] = math.log1p(fsl) / FSL_SCALE
    out[_R_NET] = (np.asarray(net, dtype=float) - st["net_mean"]) / np.maximum(st["net_std"], NET_STD_FLOOR)


def assemble(enc_rows: np.ndarray, cfg: FeatureConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Model inputs from the encoder rows of N windows, (N, L, ROW) ending at their anchors.

    Returns x_enc (N, L, c_in), x_dec (N, label_len + H, c_in), err_enc (N, L, 6), float32.
    """
    N, L, _ = enc_rows.shape
    H, c = cfg.horizon, cfg.c_in
    anchor = enc_rows[:, -1, _R_POS]  # the anchor is received, so its stored position is unmasked
    mask = enc_rows[:, :, _R_MASK]
    x_enc = np.zeros((N, L, c), dtype=np.float32)
    x_enc[:, :, REL] = (enc_rows[:, :, _R_POS] - anchor[:, None, :]) * mask[..., None]
    x_enc[:, :, VEL] = enc_rows[:, :, _R_VEL]
    x_enc[:, :, MASK] = mask
    x_enc[:, :, FSL] = enc_rows[:, :, _R_FSL]
    x_enc[:, :, INDEX] = (np.arange(L) - (L - 1)) / cfg.seq_len
    net = cfg.net_slice
    if cfg.master_features:
        m_rel, m_vel = cfg.master_slices
        m_anchor = enc_rows[:, -1, _R_MPOS]
        x_enc[:, :, m_rel] = (enc_rows[:, :, _R_MPOS] - m_anchor[:, None, :]) * mask[..., None]
        x_enc[:, :, m_vel] = enc_rows[:, :, _R_MVEL]
    if cfg.diff_features:
        d = cfg.diff_slice
        x_enc[:, :, d.start:d.start + 6] = enc_rows[:, :, _R_PDIFF]
        x_enc[:, :, d.start + 6:d.stop] = enc_rows[:, :, _R_MDIFF]
    if cfg.network_features:
        x_enc[:, :, net] = enc_rows[:, :, _R_NET]
    x_dec = np.zeros((N, cfg.dec_len, c), dtype=np.float32)
    x_dec[:, : cfg.label_len] = x_enc[:, L - cfg.label_len:]
    k = np.arange(1, H + 1)
    ph = x_dec[:, cfg.label_len:]  # placeholders: values 0, mask 0, fsl = k, index, network of tick s
    ph[:, :, FSL] = np.log1p(k) / FSL_SCALE
    ph[:, :, INDEX] = k / cfg.seq_len
    if cfg.anchor_velocity_placeholders:
        ph[:, :, VEL] = x_enc[:, -1, None, VEL]
        if cfg.master_features:
            ph[:, :, cfg.master_slices[1]] = x_enc[:, -1, None, cfg.master_slices[1]]
    if cfg.network_features:
        ph[:, :, net] = enc_rows[:, -1, None, _R_NET]
    return x_enc, x_dec, enc_rows[:, :, _R_ERR].astype(np.float32)
