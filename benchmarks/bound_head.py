"""A distributional head as the bound's difficulty score, against the shadow EWMA σ (issue 11, selection).

The issue: "for the neural models, try a distributional head (quantile/pinball or Gaussian NLL) as the
difficulty score; keep it only if it gives narrower bounds at the same coverage on user C".

The head: a linear layer on the network's last hidden state at each forecast step (the input of its output
projection, d_model numbers per step h = 1..H) plus a bias per step, giving log s(h) per arm; trained with the
Gaussian negative log-likelihood of the forecast's 3-D error per arm (isotropic: ‖e‖²/2s² + 3 log s) on the
training users' streams of all nine conditions (trace seed 0), the forecaster frozen. Why post hoc and frozen:
the point forecasts stay exactly the default checkpoint's (issue 12's ratios do not move), and whether the
network's features carry the error's scale is the question, which a probe on them answers.

The bounds compared, each Mondrian by k-bin and calibrated (split conformal, no online update: γ = 0, so the
difficulty score alone is compared) on user C's traces 100-102 of all nine conditions, scored on C's 103-104:

- ``sigma``: the shipped score, σ^β(bin) · k^ρ (β = 0.4, 0.2 in 31+; ρ = 0.75);
- ``head β``: s(min(k, H))^β · max(k/H, 1)^ρ, β ∈ {0.5, 0.75, 1};
- ``both β``: σ^β(bin) · s(min(k, H))^β · max(k/H, 1)^ρ.

Printed per condition: coverage of the lost steps (both arms) and mean radius (mm), then the pooled coverage
and the mean radius after scaling each bound's radii by the one factor that gives exactly 95.0 % pooled on the
scoring traces (the radius "at the same coverage").

    PYTHONPATH=src python benchmarks/bound_head.py --data ../shared/data/jigsaws --checkpoint runs/kt_s0
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np
import torch

from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import load_task, split_by_user
from tipcast.network import CONDITIONS
from tipcast.network.stream import ReceivedStream, frames_since_received, last_received_index
from tipcast.neural.forecast import predict_source
from tipcast.neural.windows import build_source
from tipcast.protocol.metrics import GAP_BINS
from tipcast.protocol.streams import make_streams
from tipcast.safety.bounds import ConformalBound, k_bin
from tipcast.safety.conformal import _bin_quantiles
from tipcast.safety.shadow import arm_norms


def hidden_forecasts(est: NeuralEstimator, streams: Sequence[ReceivedStream], anchors: str = "loss"
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(hidden (N, H, d), forecast errors (N, H, 2) m, valid (N, H), anchor tick per stream (N,)) at the
    forecasts the estimator uses; the hidden state is the input of the network's output projection."""
    src = build_source(streams, est.prior, est.stats, est.feature_config, anchors=anchors)
    feats: list[np.ndarray] = []
    proj = est.model.net.projection
    hook = proj.register_forward_pre_hook(lambda _m, inp: feats.append(inp[0].float().numpy().copy()))
    try:
        fc, keep = predict_source(est.model, src, est.prior, est.stats, 1024, proj=est._proj)
    finally:
        hook.remove()
    H = est.feature_config.horizon
    valid = src.valid[src.anchors[:, None] + np.arange(1, H + 1)]
    err = arm_norms(fc - keep["truth"])
    return np.concatenate(feats), err, valid, src.anchors


class ErrorHead(torch.nn.Module):
    """log s (per step, per arm) = W · hidden + b_h."""

    def __init__(self, d: int, H: int) -> None:
        super().__init__()
        self.lin = torch.nn.Linear(d, 2)
        self.bias = torch.nn.Parameter(torch.full((H, 2), -7.0))  # e^-7 m ≈ 1 mm: a sane start

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.lin(h) + self.bias


def fit_head(hidden: np.ndarray, err: np.ndarray, valid: np.ndarray, steps: int = 600, seed: int = 0
             ) -> ErrorHead:
    """Gaussian NLL of the 3-D error per arm, full batch Adam (the forecaster frozen)."""
    torch.manual_seed(seed)
    h = torch.from_numpy(hidden)
    e2 = torch.from_numpy((err**2).astype(np.float32))
    m = torch.from_numpy(valid.astype(np.float32))[..., None]
    head = ErrorHead(hidden.shape[-1], hidden.shape[1])
    opt = torch.optim.Adam(head.parameters(), lr=0.02)
    for i in range(steps):
        log_s = head(h)
        nll = (e2 * torch.exp(-2 * log_s) / 2 + 3 * log_s) * m
        loss = nll.sum() / m.sum() / 2
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i % 200 == 0 or i == steps - 1:
            print(f"  head step {i}: NLL {loss.item():.4f}", flush=True)
    return head


def lost_ticks(est: NeuralEstimator, head: ErrorHead, bound: ConformalBound, streams: Sequence[ReceivedStream]
               ) -> dict[str, np.ndarray]:
    """Per (lost tick, arm) of ``streams``: k, error, σ (the reference's, frozen at the anchor), s(min(k,H))
    from the head at the anchor, and the stream's condition index."""
    out: dict[str, list[np.ndarray]] = {x: [] for x in ("k", "err", "sigma", "s", "cond")}
    H = est.feature_config.horizon
    for st in streams:
        hidden, _, _, anchors = hidden_forecasts(est, [st])
        with torch.no_grad():
            s_all = torch.exp(head(torch.from_numpy(hidden))).double().numpy()  # (n, H, 2)
        est_pos = est.estimate(st)
        rec = st.received
        k = frames_since_received(rec)
        last = last_received_index(rec)
        lost = (k >= 1) & (last >= 0)
        _, _, sig = bound.reference.offline(st.trial.frames, rec)
        sig = np.where(np.isnan(sig), bound.sigma_default, sig)
        n = np.searchsorted(anchors - (est.feature_config.seq_len - 1), last[lost])
        out["k"].append(k[lost])
        out["err"].append(arm_norms(est_pos - st.truth)[lost])
        out["sigma"].append(sig[lost])
        out["s"].append(s_all[n, np.minimum(k[lost], H) - 1])
        out["cond"].append(np.full(int(lost.sum()), list(CONDITIONS).index(st.condition)))
    return {x: np.concatenate(v) for x, v in out.items()}


def scales(d: dict[str, np.ndarray], bound: ConformalBound, H: int) -> dict[str, np.ndarray]:
    """(n, 2) scale per (lost tick, arm) of every candidate bound."""
    k = d["k"].astype(float)
    bins = k_bin(d["k"])
    beta = bound.power[bins][:, None]
    rho = bound.k_power
    far = np.maximum(k / H, 1.0)[:, None] ** rho
    out = {"sigma": d["sigma"] ** beta * k[:, None] ** rho}
    for b in (0.5, 0.75, 1.0):
        out[f"head {b}"] = d["s"] ** b * far
        out[f"both {b}"] = d["sigma"] ** beta * d["s"] ** b * far
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--checkpoint", default="runs/kt_s0")
    ap.add_argument("--task", default="Knot_Tying")
    a = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.time()
    split = split_by_user(load_task(a.data, a.task))
    est = NeuralEstimator.from_checkpoint(a.checkpoint)
    train = [s for c in CONDITIONS for s in make_streams(split.train, c, [0])]
    est.fit(train)
    ref = DampedVelocity().fit(train)
    bound = ConformalBound(ref.gain_, ref.tau_)
    hidden, err, valid, _ = hidden_forecasts(est, train)
    print(f"head training windows: {len(hidden)} ({time.time() - t0:.0f} s)", flush=True)
    head = fit_head(hidden, err, valid)
    del hidden
    H = est.feature_config.horizon

    def val_streams(seeds: list[int]) -> list[ReceivedStream]:
        return [s for c in CONDITIONS for s in make_streams(split.val, c, seeds)]

    cal = lost_ticks(est, head, bound, val_streams([100, 101, 102]))
    bound.sigma_default = np.nanmedian(cal["sigma"], axis=0)
    score = lost_ticks(est, head, bound, val_streams([103, 104]))
    print(f"calibration / scoring lost ticks: {len(cal['k'])} / {len(score['k'])} ({time.time() - t0:.0f} s)")
    sc_cal, sc_score = scales(cal, bound, H), scales(score, bound, H)
    bins_cal, bins_score = np.repeat(k_bin(cal["k"]), 2), k_bin(score["k"])
    print("| bound | " + " | ".join(CONDITIONS) + " | pooled cov | radius mm | radius at 95.0 % |")
    print("|---|" + "---|" * (len(CONDITIONS) + 3))
    for name in sc_cal:
        q = _bin_quantiles((cal["err"] / sc_cal[name]).ravel(), bins_cal, bound.alpha)
        r = q[bins_score][:, None] * sc_score[name]
        inside = score["err"] <= r
        cells = [f"{100 * inside[score['cond'] == i].mean():.1f} / {1e3 * r[score['cond'] == i].mean():.2f}"
                 for i in range(len(CONDITIONS))]
        ratio = score["err"] / r  # the factor each tick needs to be covered; its 95 % quantile equalises
        f = np.quantile(ratio, 0.95)
        print(f"| {name} | " + " | ".join(cells) + f" | {100 * inside.mean():.2f} | {1e3 * r.mean():.3f} | "
              f"{1e3 * f * r.mean():.3f} |", flush=True)
    print("\nMean radius (mm) at exactly 95.0 % per condition (each bound's radii scaled per condition):")
    print("| bound | " + " | ".join(CONDITIONS) + " |\n|---|" + "---|" * len(CONDITIONS))
    for name in sc_cal:
        q = _bin_quantiles((cal["err"] / sc_cal[name]).ravel(), bins_cal, bound.alpha)
        r = q[bins_score][:, None] * sc_score[name]
        cells = []
        for i in range(len(CONDITIONS)):
            m = score["cond"] == i
            cells.append(f"{1e3 * np.quantile(score['err'][m] / r[m], 0.95) * r[m].mean():.3f}")
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("\nMean radius (mm) at exactly 95.0 % per k-bin (all conditions pooled):")
    print("| bound | " + " | ".join(label for label, _, _ in GAP_BINS) + " |\n|---|" + "---|" * len(GAP_BINS))
    for name in sc_cal:
        q = _bin_quantiles((cal["err"] / sc_cal[name]).ravel(), bins_cal, bound.alpha)
        r = q[bins_score][:, None] * sc_score[name]
        cells = []
        for b in range(len(GAP_BINS)):
            m = bins_score == b
            cells.append(f"{1e3 * np.quantile(score['err'][m] / r[m], 0.95) * r[m].mean():.3f}")
        print(f"| {name} | " + " | ".join(cells) + " |")
    print(f"({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
