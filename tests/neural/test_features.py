"""The vectorised feature pipeline against naive per-tick / per-window computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tests.training.helpers import CFG, PRIOR, random_stream, short_trials, stats_for

from tipcast.kinematics.schema import DT, SCHEMA
from tipcast.network.stream import ReceivedStream
from tipcast.neural.features import (
    FSL_SCALE,
    NET_STD_FLOOR,
    ROW,
    FeatureConfig,
    FeatureStats,
    step_row,
    stream_rows,
)
from tipcast.neural.windows import build_source


def _naive_received(x_row: np.ndarray, stream, t: int, s: int, st: dict, cfg: FeatureConfig, d0: int
                    ) -> np.ndarray:
    """The channels of received tick t (anchor s) into ``x_row``; returns the err channels of t."""
    f = stream.trial.frames
    pos, vel = f[:, SCHEMA.psm_position], f[:, SCHEMA.psm_velocity]
    mpos, mvel = f[:, SCHEMA.master_position], f[:, SCHEMA.master_velocity]
    rec = stream.received
    x_row[0:6] = (pos[t] - pos[s]) / st["pos_scale"]
    x_row[6:12] = (vel[t] - st["vel_mean"]) / st["vel_std"]
    x_row[12] = 1.0
    if cfg.master_features:
        x_row[15:21] = (mpos[t] - mpos[s]) / st["mpos_scale"]
        x_row[21:27] = (mvel[t] - st["mvel_mean"]) / st["mvel_std"]
    if cfg.diff_features and t >= 1 and rec[t - 1]:
        x_row[d0:d0 + 6] = (pos[t] - pos[t - 1]) / st["pdiff_scale"]
        x_row[d0 + 6:d0 + 12] = (mpos[t] - mpos[t - 1]) / st["mdiff_scale"]
    prev = [r for r in range(t) if rec[r]]
    if not prev:
        return np.zeros(6)
    r = prev[-1]
    k = t - r
    pred = pos[r] + PRIOR.gain * DT * PRIOR.tau * (1 - math.exp(-k / PRIOR.tau)) * vel[r]
    return (pred - pos[t]) / st["err_sigma"]


def _naive_decoder(x: np.ndarray, cfg: FeatureConfig, net: slice) -> np.ndarray:
    """Start tokens (the last label_len encoder rows), then H placeholders."""
    L, H = cfg.seq_len, cfg.horizon
    dec = np.zeros((cfg.label_len + H, cfg.c_in))
    dec[: cfg.label_len] = x[L - cfg.label_len:]
    for k in range(1, H + 1):
        dec[cfg.label_len + k - 1, 13] = math.log1p(k) / FSL_SCALE
        dec[cfg.label_len + k - 1, 14] = k / L
        if cfg.network_features:
            dec[cfg.label_len + k - 1, net] = x[-1, net]
        if cfg.anchor_velocity_placeholders:
            dec[cfg.label_len + k - 1, 6:12] = x[-1, 6:12]
            if cfg.master_features:
                dec[cfg.label_len + k - 1, 21:27] = x[-1, 21:27]
    return dec


def naive_window(stream, s: int, stats: FeatureStats, cfg: FeatureConfig) -> dict:
    """Every channel of the window anchored at received tick s, written from the definitions, tick by tick."""
    st = stats.arrays()
    L, H = cfg.seq_len, cfg.horizon
    pos = stream.trial.frames[:, SCHEMA.psm_position]
    vel = stream.trial.frames[:, SCHEMA.psm_velocity]
    rec = stream.received
    # layout written out: rel 0:6, vel 6:12, mask 12, fsl 13, index 14, [mrel 15:21, mvel 21:27],
    # [pdiff, mdiff: the next 12], net last
    d0 = 27 if cfg.master_features else 15
    n0 = d0 + (12 if cfg.diff_features else 0)
    net = slice(n0, n0 + 3)
    x = np.zeros((L, cfg.c_in))
    err = np.zeros((L, 6))
    for j in range(L):
        t = s - L + 1 + j
        x[j, 14] = (j - (L - 1)) / L
        if t < 0:
            continue  # padding
        last = [r for r in range(t + 1) if rec[r]]
        fsl = t - last[-1] if last else t + 1
        x[j, 13] = math.log1p(fsl) / FSL_SCALE
        if cfg.network_features:
            x[j, net] = (stream.features[t] - st["net_mean"]) / np.maximum(st["net_std"], NET_STD_FLOOR)
        if rec[t]:
            err[j] = _naive_received(x[j], stream, t, s, st, cfg, d0)
        elif last:
            err[j] = math.sqrt(fsl)
    dec = _naive_decoder(x, cfg, net)
    lost = np.zeros(H, bool)
    target = np.zeros((H, 6))
    prior = np.zeros((H, 6))
    for k in range(1, H + 1):
        prior[k - 1] = pos[s] + PRIOR.gain * DT * PRIOR.tau * (1 - math.exp(-k / PRIOR.tau)) * vel[s]
        if s + k < len(rec) and not rec[s + 1: s + k + 1].any():
            lost[k - 1] = True
            target[k - 1] = (pos[s + k] - prior[k - 1]) / np.asarray(stats.target_scale)[k - 1]
    return {"x_enc": x, "x_dec": dec, "err_enc": err, "lost": lost, "target": target, "prior": prior}


@pytest.mark.parametrize("seed,master,network,ph_vel,diff", [(0, True, True, False, False),
                                                              (1, False, True, True, True),
                                                              (2, True, False, True, False),
                                                              (3, True, True, False, True)])
def test_window_builder_matches_naive(seed: int, master: bool, network: bool, ph_vel: bool, diff: bool
                                      ) -> None:
    rng = np.random.default_rng(seed)
    trials = short_trials(2, T=int(rng.integers(60, 120)), seed=seed)
    streams = [random_stream(t, rng) for t in trials]
    cfg = FeatureConfig(seq_len=CFG.seq_len, label_len=CFG.label_len, horizon=CFG.horizon,
                        master_features=master, network_features=network,
                        anchor_velocity_placeholders=ph_vel, diff_features=diff)
    stats = stats_for(trials, cfg=cfg, streams=streams)
    for anchors in ("loss", "all"):
        src = build_source(streams, PRIOR, stats, cfg, anchors=anchors)
        assert len(src) > 5
        b = src.batch(np.arange(len(src)), PRIOR, stats)
        for n in range(len(src)):
            stream = streams[src.stream_of[n]]
            s = int(src.anchors[n] - sum(len(x) + cfg.seq_len - 1 + cfg.horizon
                                         for x in streams[: src.stream_of[n]]) - (cfg.seq_len - 1))
            assert stream.received[s]
            if anchors == "loss":
                assert not stream.received[s + 1]
            ref = naive_window(stream, s, stats, cfg)
            for key in ("x_enc", "x_dec", "err_enc", "target", "prior"):
                np.testing.assert_allclose(b[key][n], ref[key], atol=2e-5, rtol=1e-5,
                                           err_msg=f"{key} at s={s}")
            np.testing.assert_array_equal(b["lost"][n], ref["lost"])


def test_step_rows_equal_stream_rows() -> None:
    rng = np.random.default_rng(5)
    trial = short_trials(1, T=150)[0]
    stream = random_stream(trial, rng)
    stream.received[:3] = False  # the stream starts with losses: nothing known yet
    stats = stats_for([trial], streams=[stream])
    ref = stream_rows(trial.frames, stream.received, stream.features, PRIOR, stats)
    state = {"p": None, "v": None, "k": 0, "t": 0}
    out = np.zeros(ROW)
    for t in range(len(trial)):
        step_row(trial.frames[t] if stream.received[t] else None, stream.features[t], state, PRIOR,
                 stats.arrays(), out)
        np.testing.assert_allclose(out, ref[t], atol=1e-12, err_msg=f"tick {t}")


def test_rows_are_causal() -> None:
    rng = np.random.default_rng(7)
    trial = short_trials(1, T=120)[0]
    stream = random_stream(trial, rng)
    stats = stats_for([trial])
    ref = stream_rows(trial.frames, stream.received, stream.features, PRIOR, stats)
    frames = trial.frames.copy()
    frames[60:] += rng.normal(size=frames[60:].shape)
    received = stream.received.copy()
    received[60:] = ~received[60:]
    other = stream_rows(frames, received, stream.features, PRIOR, stats)
    np.testing.assert_array_equal(other[:60], ref[:60])


def test_stats_round_trip_and_shapes() -> None:
    trials = short_trials(2)
    stats = stats_for(trials)
    assert np.asarray(stats.target_scale).shape == (CFG.horizon, 6)
    # the prior's error grows with the horizon step
    ts = np.asarray(stats.target_scale).mean(1)
    assert ts[-1] > ts[0]
    again = FeatureStats.from_dict(stats.to_dict())
    assert again == stats


@pytest.mark.parametrize("master,network,diff,c_in", [(True, True, False, 30), (True, False, False, 27),
                                                       (False, True, False, 18), (False, False, False, 15),
                                                       (True, True, True, 42), (False, True, True, 30),
                                                       (False, False, True, 27)])
def test_feature_switches(master: bool, network: bool, diff: bool, c_in: int) -> None:
    cfg = FeatureConfig(seq_len=12, label_len=4, horizon=6, network_features=network, master_features=master,
                        diff_features=diff)
    assert cfg.c_in == len(cfg.channel_names) == c_in
    if network:  # the network channels are always the last three
        net = ("loss_rate", "latency", "jitter")
        assert cfg.channel_names[cfg.net_slice] == net == cfg.channel_names[-3:]
    if diff:
        names = cfg.channel_names[cfg.diff_slice]
        assert names[0] == "pdiff_lx" and names[-1] == "mdiff_rz" and len(names) == 12
    trial = short_trials(1, T=80)[0]
    stream = random_stream(trial, np.random.default_rng(0))
    stats = stats_for([trial], cfg=cfg)
    src = build_source([stream], PRIOR, stats, cfg)
    b = src.batch(np.arange(len(src)), PRIOR, stats)
    assert b["x_enc"].shape[-1] == b["x_dec"].shape[-1] == c_in


def test_master_channels_are_informative_and_normalised() -> None:
    """The master channels are not all zero, are O(1) after normalisation, and the anchor tick's master
    position is 0 (relative to itself)."""
    trials = short_trials(2, T=200)
    streams = [random_stream(t, np.random.default_rng(3)) for t in trials]
    stats = stats_for(trials, streams=streams)
    assert np.all(np.asarray(stats.mpos_scale) > 1e-5) and np.all(np.asarray(stats.mvel_std) > 1e-6)
    src = build_source(streams, PRIOR, stats, CFG, anchors="all")
    b = src.batch(np.arange(len(src)), PRIOR, stats)
    m_rel, m_vel = CFG.master_slices
    x = b["x_enc"]
    np.testing.assert_array_equal(x[:, -1, m_rel], 0.0)
    rec = x[:, :, 12] == 1
    for sl in (m_rel, m_vel):
        v = x[:, :, sl][rec]
        assert 0.2 < float(np.sqrt((v**2).mean())) < 5.0
    np.testing.assert_array_equal(x[:, :, 15:27][~rec], 0.0)  # lost ticks and padding carry zeros


def test_diff_channels_are_normalised_and_zero_across_losses() -> None:
    """The difference channels are O(1) where ticks t and t-1 are both received, and exactly 0 where either
    is lost (a difference across a gap would be a multi-frame step at 1-step scale); old stats load."""
    trials = short_trials(2, T=200)
    streams = [random_stream(t, np.random.default_rng(4)) for t in trials]
    cfg = FeatureConfig(seq_len=CFG.seq_len, label_len=CFG.label_len, horizon=CFG.horizon, diff_features=True)
    stats = stats_for(trials, cfg=cfg, streams=streams)
    src = build_source(streams, PRIOR, stats, cfg, anchors="all")
    b = src.batch(np.arange(len(src)), PRIOR, stats)
    x = b["x_enc"]
    rec = x[:, :, 12] == 1
    both = rec.copy()
    both[:, 1:] &= rec[:, :-1]
    both[:, 0] = False  # t-1 lies outside the window: not checked here
    d = x[:, :, cfg.diff_slice]
    for sl in (slice(0, 6), slice(6, 12)):
        v = d[:, :, sl][both]
        assert 0.3 < float(np.sqrt((v**2).mean())) < 3.0
    np.testing.assert_array_equal(d[~rec], 0.0)
    np.testing.assert_array_equal(d[:, 1:][~rec[:, :-1]], 0.0)
    old = {k: v for k, v in stats.to_dict().items() if k not in ("pdiff_scale", "mdiff_scale")}
    assert FeatureStats.from_dict(old).pdiff_scale == [1.0] * 6


def test_bad_geometry_is_rejected() -> None:
    with pytest.raises(ValueError, match="label_len"):
        FeatureConfig(seq_len=8, label_len=9)


def test_loss_only_training_keeps_live_latency_in_range() -> None:
    """Trained on loss-only presets (latency/jitter all zero), a live link's ~0.3 ms latency must reach the
    model as a small input, not as hundreds of standard deviations (NET_STD_FLOOR)."""
    trial = short_trials(1, T=80)[0]
    T = len(trial)
    received = np.ones(T, bool)
    loss_only = np.zeros((T, 3))
    loss_only[:, 0] = np.linspace(0.0, 0.5, T)
    stats = stats_for([trial], streams=[ReceivedStream(trial=trial, received=received, features=loss_only)])
    live = loss_only.copy()
    live[:, 1:] = 3e-4  # 0.3 ms latency and jitter, as measured on loopback
    a = stream_rows(trial.frames, received, loss_only, PRIOR, stats)
    b = stream_rows(trial.frames, received, live, PRIOR, stats)
    assert np.abs(b - a).max() < 0.05
    assert np.abs(b - a).max() > 0  # the latency channels are still seen
