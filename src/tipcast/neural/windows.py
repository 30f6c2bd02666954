"""Many streams at once: their tick rows laid end to end, padded, with the anchors whose windows are forecast.

Used by the trainer (every training window) and by the estimator's batched ``estimate`` (the windows of
received ticks followed by a loss), so both read windows the same way.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream, last_received_index
from tipcast.neural.features import ROW, FeatureConfig, FeatureStats, assemble, stream_rows
from tipcast.neural.prior import DampedPrior

#: windows per forward pass at inference (batched estimates, lost tables, validation, the error head's fit).
#: Measured on one CPU thread (``experiments/neural_models``): against 1024, the attention models'
#: lost tables take 0.56-0.67x the time (a 1024-window batch's attention scores are 38 MB a tensor, out of
#: cache and mapped afresh by every call), the recurrent and convolutional ones' 0.9-0.95x; the forecasts are
#: bit-identical
INFERENCE_BATCH = 256


@dataclass
class WindowSource:
    """Tick rows of many streams laid end to end, each as [L-1 padding][T ticks][H tail], plus anchors.

    ``anchors`` are global row indices of received ticks s; windows are gathered per batch with index
    arrays (no Python loop over ticks or windows), so a source of 10^5 windows stays small in memory.
    """

    cfg: FeatureConfig
    rows: np.ndarray  # (N_rows, ROW)
    pos: np.ndarray  # (N_rows, 6) true PSM position, m (0 on padding)
    vel: np.ndarray  # (N_rows, 6) PSM velocity, m/s (raw)
    fsl: np.ndarray  # (N_rows,) int frames since last received (-1 on padding)
    net: np.ndarray  # (N_rows, 3) raw network features (loss rate, latency s, jitter s)
    valid: np.ndarray  # (N_rows,) bool: a real tick
    anchors: np.ndarray  # (N_windows,) global rows
    stream_of: np.ndarray  # (N_windows,) index of the stream the window belongs to
    group_of: np.ndarray  # (N_windows,) condition index (for per-condition metrics)
    groups: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.anchors)

    def batch(self, which: np.ndarray, prior: DampedPrior, stats: FeatureStats) -> dict[str, np.ndarray]:
        """Windows ``which`` (indices into ``anchors``) as model inputs, targets and bookkeeping."""
        cfg = self.cfg
        L, H = cfg.seq_len, cfg.horizon
        g = self.anchors[which]
        enc = self.rows[g[:, None] + np.arange(-L + 1, 1)]
        x_enc, x_dec, err = assemble(enc, cfg)
        hz = g[:, None] + np.arange(1, H + 1)  # horizon rows (the H-row tail keeps them in range)
        p_s, v_s = self.pos[g], self.vel[g]
        prior_h = p_s[:, None, :] + prior.offsets(v_s, H)
        scale = np.asarray(stats.target_scale, dtype=float)
        lost = self.valid[hz] & (self.fsl[hz] == np.arange(1, H + 1))
        target = np.where(lost[..., None], (self.pos[hz] - prior_h) / scale, 0.0)
        return {"x_enc": x_enc, "x_dec": x_dec, "err_enc": err, "target": target.astype(np.float32),
                "lost": lost, "prior": prior_h, "truth": self.pos[hz], "anchor": p_s, "net": self.net[g],
                "group": self.group_of[which]}


def build_source(streams: Sequence[ReceivedStream], prior: DampedPrior, stats: FeatureStats,
                 cfg: FeatureConfig, anchors: str = "loss", groups: Sequence[str] | None = None
                 ) -> WindowSource:
    """Lay ``streams`` end to end and pick anchors.

    ``anchors="loss"``: received ticks s followed by a lost tick s+1 — exactly the forecasts the estimator
    uses, each lost step scored once (by the last received packet before it), as the primary metric pools
    them. ``"all"``: every received tick.
    """
    L, H = cfg.seq_len, cfg.horizon
    group_names = tuple(groups) if groups is not None else tuple(sorted({s.condition for s in streams}))
    rows_l, pos_l, vel_l, fsl_l, val_l, anc_l, sid_l, grp_l, net_l = [], [], [], [], [], [], [], [], []
    offset = 0
    for i, s in enumerate(streams):
        T = len(s)
        frames = s.trial.frames
        rec = s.received
        rows = stream_rows(frames, rec, s.features, prior, stats)
        t = np.arange(T)
        last = last_received_index(rec)
        fsl = np.where(last >= 0, t - last, -1)
        pad_f, pad_t = L - 1, H
        n = pad_f + T + pad_t
        rows_l.append(np.concatenate([np.zeros((pad_f, ROW)), rows, np.zeros((pad_t, ROW))]))
        pos_l.append(np.concatenate([np.zeros((pad_f, 6)), s.truth, np.zeros((pad_t, 6))]))
        vel_l.append(np.concatenate([np.zeros((pad_f, 6)), frames[:, SCHEMA.psm_velocity],
                                     np.zeros((pad_t, 6))]))
        fsl_l.append(np.concatenate([np.full(pad_f, -1), fsl, np.full(pad_t, -1)]))
        net_l.append(np.concatenate([np.zeros((pad_f, 3)), s.features, np.zeros((pad_t, 3))]))
        val_l.append(np.concatenate([np.zeros(pad_f, bool), np.ones(T, bool), np.zeros(pad_t, bool)]))
        if anchors == "loss":
            a = np.flatnonzero(rec[:-1] & ~rec[1:])
        elif anchors == "all":
            a = np.flatnonzero(rec)
        else:
            raise ValueError(f"anchors must be 'loss' or 'all', got {anchors!r}")
        anc_l.append(a + offset + pad_f)
        sid_l.append(np.full(len(a), i))
        grp_l.append(np.full(len(a), group_names.index(s.condition) if s.condition in group_names else -1))
        offset += n
    cat = np.concatenate
    return WindowSource(cfg=cfg, rows=cat(rows_l), pos=cat(pos_l), vel=cat(vel_l), fsl=cat(fsl_l),
                        net=cat(net_l), valid=cat(val_l), anchors=cat(anc_l).astype(np.int64),
                        stream_of=cat(sid_l), group_of=cat(grp_l), groups=group_names)
