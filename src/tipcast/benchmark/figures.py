"""The report's figures (PNG, matplotlib's Agg backend: no display needed).

- ``fig2_loss_channel.png``: Fig. 2 analogue — loss pattern over 1000 steps, original vs received x/y/z;
- ``fig4_predictions.png``: Fig. 4 analogue — predicted vs true x/y/z over 200 steps under bursty loss;
- ``error_vs_gap.png``: RMSE (mm, log) by frames since the last packet, one line per estimator;
- ``playout_delay.png``: RMSE (mm) on lost steps vs playout delay D;
- ``safety_burst.png``: estimate, error bound (shaded radius), governor command and truth through a burst;
- ``safety_r_max.png``: the governor's hold threshold r_max: time held against the command's error.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tipcast.benchmark.grid import R_MAX_SWEEP_MM, CellCache, CellKey  # noqa: E402
from tipcast.benchmark.results import Results, Row, condition_sets  # noqa: E402
from tipcast.io import save_figure
from tipcast.kinematics.schema import FRAME_RATE_HZ  # noqa: E402
from tipcast.kinematics.splits import Split  # noqa: E402
from tipcast.network import transmit  # noqa: E402
from tipcast.network.plot import plot_loss_figure  # noqa: E402
from tipcast.network.stream import runs  # noqa: E402
from tipcast.protocol.metrics import GAP_BINS  # noqa: E402
from tipcast.safety.governor import HOLDING  # noqa: E402

AXES = ("x", "y", "z")
DPI = 130
#: one colour per estimator across every figure (classical dashed, neural solid, the Informer thick red)
COLORS = {
    "hold-last": "#7f7f7f",
    "linear": "#bcbd22",
    "velocity": "#17becf",
    "damped-velocity": "#1f77b4",
    "kalman-cv": "#9467bd",
    "kalman-ca": "#8c564b",
    "informer": "#d62728",
    "lstm": "#2ca02c",
    "gru": "#ff7f0e",
    "rnn": "#e377c2",
    "tcn": "#000000",
    "transformer": "#8da0cb",
    "combined": "#ff9896",
}


def _style(row: Row) -> dict:
    return {
        "color": COLORS.get(row.estimator),
        "ls": "-" if row.neural else "--",
        "lw": 2.2 if row.estimator == "informer" else 1.2,
    }


def _shade_lost(ax, received: np.ndarray, t0: int = 0, label: str | None = "lost") -> None:
    """Shade every run of lost ticks of ``received`` (tick index t0 + i)."""
    starts, lengths = runs(~np.asarray(received, bool))
    for i, (a, n) in enumerate(zip(starts, lengths, strict=True)):
        ax.axvspan(
            t0 + a - 0.5, t0 + a + n - 0.5, color="tab:red", alpha=0.15, lw=0, label=label if i == 0 else None
        )


def _save(fig, path: Path) -> Path:
    return save_figure(fig, path, dpi=DPI, bbox_inches="tight")


def fig2_loss_channel(split: Split, condition: str, path: Path, steps: int = 1000) -> Path:
    """The network engineer's Fig. 2 plot (``tipcast simulate --plot``) for the first test trial, trace 0."""
    trial = split.test[0]
    stream = transmit(trial, condition, 0)
    n = min(steps, len(stream))
    title = f"Loss channel {condition}: test trial {trial.name}, trace 0 (first {n} steps)"
    return Path(plot_loss_figure(stream, path, steps=steps, title=title))


def tick_label(arrays: dict) -> str:
    """The x label of a figure in ticks: their length in ms at the arrays' rate (``rate_hz``; prediction
    files written before it was stored are JIGSAWS' 30 Hz)."""
    rate = float(arrays.get("rate_hz", FRAME_RATE_HZ))
    return f"time step ({1e3 / rate:.4g} ms, {rate:g} Hz)"


def _window(received: np.ndarray, width: int) -> int:
    """Start of the ``width``-step window with the most lost steps after the first packet (first on ties)."""
    first = int(np.argmax(received)) if received.any() else 0
    lost = (~received).astype(int)
    lost[:first] = 0
    if len(lost) <= width:
        return 0
    c = np.concatenate([[0], np.cumsum(lost)])
    return int(np.argmax(c[width:] - c[:-width]))


def fig4_predictions(preds: list[tuple[str, dict]], condition: str, path: Path, width: int = 200) -> Path:
    """Predicted vs true left-PSM x/y/z over ``width`` steps; ``preds`` = [(label, fig.npz arrays)]."""
    ref = preds[0][1]
    rec = ref["received"]
    s = _window(rec, width)
    e = min(len(rec), s + width)
    t = np.arange(s, e)
    fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True)
    colors = ("#d62728", "#1f77b4", "tab:brown")  # the Informer red (as elsewhere), the baseline blue
    for i, ax in enumerate(axes):
        ax.plot(t, 1e3 * ref["truth"][s:e, i], color="k", lw=1.6, label="true")
        for (label, d), col in zip(preds, colors, strict=False):
            err = (
                1e3 * np.sqrt(np.mean((d["estimate"][s:e] - d["truth"][s:e])[~rec[s:e]] ** 2))
                if (~rec[s:e]).any()
                else float("nan")
            )
            ax.plot(
                t,
                1e3 * d["estimate"][s:e, i],
                color=col,
                lw=1.1,
                ls="--" if col != colors[0] else "-",
                label=f"{label} (RMSE lost, this window, 6 axes: {err:.2f} mm)" if i == 0 else label,
            )
        _shade_lost(ax, rec[s:e], t0=s, label="lost" if i == 0 else None)
        ax.set_ylabel(f"left PSM {AXES[i]} (mm)")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=2, fontsize=8, bbox_to_anchor=(0.5, 0.035))
    axes[0].set_title(
        f"Predicted vs true under {condition}: trial {str(ref['trial'])}, trace 0, steps {s}–{e - 1}\n"
        f"(the {width}-step window with the most lost steps)"
    )
    axes[-1].set_xlabel(tick_label(ref))
    return _save(fig, path)


def fig_error_vs_gap(res: Results, path: Path, reference: str = "damped-velocity") -> Path:
    """Top: RMSE (mm, log) by frames since the last packet; bottom: the same relative to ``reference``
    (the prior the neural models correct), where the learned models' gain is visible."""
    labels = [b[0] for b in GAP_BINS]
    x = np.arange(len(labels))
    fig, (ax, rax) = plt.subplots(2, 1, figsize=(10, 9), sharex=True, gridspec_kw={"height_ratios": [1.4, 1]})
    markers = "osD^v<>ph*Xd"
    curves = {}
    for i, row in enumerate(res.rows):
        pooled = res.pooled(row, res.p.conditions)
        if not pooled:
            continue
        y = np.array([np.nanmean([p["rmse_by_gap"][b]["rmse_mm"] for p in pooled]) for b in labels])
        curves[row.estimator] = y
        kw = {"marker": markers[i % len(markers)], "ms": 4, **_style(row)}
        ax.plot(x, y, label=row.label + (" (neural)" if row.neural else ""), **kw)
    ref = curves.get(reference)
    if ref is not None:
        for i, row in enumerate(res.rows):
            if row.estimator in curves and row.estimator != "kalman-ca":
                rax.plot(
                    x, curves[row.estimator] / ref, marker=markers[i % len(markers)], ms=4, **_style(row)
                )
        rax.axhline(1.0, color="k", lw=0.8)
        rax.set_ylim(0.75, 1.5)
        rax.set_ylabel(f"RMSE / {reference}")
        rax.set_title(
            f"relative to {reference} (below 1 = better; kalman-ca off the scale, not drawn)", fontsize=10
        )
        rax.grid(alpha=0.3)
    ax.set_yscale("log")
    rax.set_xticks(x, labels)
    rax.set_xlabel("frames since the last received packet (1 frame = 1/30 s)")
    ax.set_ylabel("RMSE on lost steps (mm, log scale)")
    ax.set_title(f"Error vs outage length, pooled over {', '.join(res.p.conditions)}")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, ncol=2)
    return _save(fig, path)


def fig_playout(res: Results, path: Path) -> Path:
    ds = list(res.p.playout_delays)
    sets = condition_sets(res)
    fig, axes = plt.subplots(1, len(sets), figsize=(6.5 * len(sets), 5), squeeze=False)
    for ax, (_, conds) in zip(axes[0], sets, strict=True):
        for row in res.rows:
            y = [res.stat(row, conds, "rmse_lost_mm", playout=d)[0] for d in ds]
            if np.all(np.isnan(y)):
                continue
            ax.plot(ds, y, marker="o", ms=4, label=row.label, **_style(row))
        ax.set_xticks(ds)
        ax.set_xlabel("playout delay D (frames)")
        ax.set_ylabel("RMSE on lost steps (mm)")
        ax.set_title(f"pooled over {', '.join(conds)}")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8, ncol=2)
    fig.suptitle("Accuracy vs playout delay D: the estimate of tick t may use packets ≤ t + D")
    return _save(fig, path)


def _burst_window(received: np.ndarray, width: int) -> tuple[int, int]:
    """``width`` ticks around the longest outage after the first packet (it starts a quarter in)."""
    first = int(np.argmax(received)) if received.any() else 0
    starts, lengths = runs(~np.asarray(received, bool))
    keep = starts > first
    if not keep.any():
        return 0, min(len(received), width)
    j = int(np.argmax(np.where(keep, lengths, -1)))
    s = max(0, int(starts[j]) - width // 4)
    return s, min(len(received), s + max(width, int(lengths[j]) + width // 2))


def fig_safety_burst(preds: list[tuple[str, dict]], condition: str, path: Path, width: int = 150) -> Path:
    """Per estimator (columns): left-PSM x with the estimate's bound (± the 3-D radius, a conservative band
    on one axis), the governor's command and the truth (top); the left arm's 3-D error of estimate and
    command against the radius, held ticks marked (bottom). ``preds``: [(label, fig.npz arrays)]."""
    fig, axes = plt.subplots(2, len(preds), figsize=(6.5 * len(preds), 7), squeeze=False, sharex="col")
    for j, (label, d) in enumerate(preds):
        rec = d["received"]
        s, e = _burst_window(rec, width)
        t = np.arange(s, e)
        est, cmd, truth = 1e3 * d["estimate"][s:e], 1e3 * d["command"][s:e], 1e3 * d["truth"][s:e]
        r = 1e3 * d["radius"][s:e, 0]
        r_plot = np.where(np.isfinite(r), r, np.nan)
        ax, eax = axes[0][j], axes[1][j]
        ax.fill_between(t, est[:, 0] - r_plot, est[:, 0] + r_plot, color="tab:blue", alpha=0.18, lw=0,
                        label="estimate ± radius (95 %)")
        ax.plot(t, truth[:, 0], color="k", lw=1.5, label="true")
        ax.plot(t, est[:, 0], color="tab:blue", lw=1.1, label="estimate")
        ax.plot(t, cmd[:, 0], color="tab:orange", lw=1.3, ls="--", label="command (governor)")
        _shade_lost(ax, rec[s:e], t0=s, label="lost")
        ax.set_ylabel("left PSM x (mm)")
        ax.set_title(f"{label}: {condition}, trial {str(d['trial'])}, trace 0", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
        eax.plot(t, r_plot, color="tab:blue", lw=1.0, ls=":", label="radius r(t)")
        eax.plot(t, np.linalg.norm(est[:, :3] - truth[:, :3], axis=1), color="tab:blue", lw=1.1,
                 label="‖estimate − truth‖")
        eax.plot(t, np.linalg.norm(cmd[:, :3] - truth[:, :3], axis=1), color="tab:orange", lw=1.1, ls="--",
                 label="‖command − truth‖")
        held = d["state"][s:e, 0] == HOLDING
        if held.any():
            eax.plot(t[held], np.zeros(held.sum()), "|", color="tab:red", ms=8, label="holding (r > r_max)")
        _shade_lost(eax, rec[s:e], t0=s, label=None)
        eax.set_ylabel("left arm 3-D error (mm)")
        eax.set_xlabel(tick_label(preds[0][1]))
        eax.grid(alpha=0.3)
        eax.legend(fontsize=7, loc="upper left")
    fig.suptitle("Error bound and governor through the longest burst of the first test trial")
    return _save(fig, path)


def fig_r_max(points: dict[str, list[tuple[float, dict]]], condition: str, path: Path) -> Path:
    """Per estimator, one point per r_max (labelled): held fraction of lost steps against the command's
    lost-step RMSE (left) and its share of lost steps more than 5 mm off (right). ``points``:
    {label: [(r_max mm, {held_fraction, cmd_rmse_lost_mm, lost_over_5mm}), ...]}."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    for label, pts in points.items():
        held = [100 * m["held_fraction"] for _, m in pts]
        for ax, key, scale in ((axes[0], "cmd_rmse_lost_mm", 1.0), (axes[1], "lost_over_5mm", 100.0)):
            y = [scale * m[key] for _, m in pts]
            ax.plot(held, y, marker="o", ms=5, color=COLORS.get(label.split(" ")[0]), label=label)
            for (r, _), x, yy in zip(pts, held, y, strict=True):
                ax.annotate("∞" if np.isinf(r) else f"{r:g}", (x, yy), textcoords="offset points",
                            xytext=(4, 4), fontsize=7)
    axes[0].set_ylabel("command RMSE on lost steps (mm)")
    axes[1].set_ylabel("lost steps with the command > 5 mm off (%)")
    for ax in axes:
        ax.set_xlabel("held (% of lost steps)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"The governor's hold threshold r_max (mm, at each point) under {condition}")
    return _save(fig, path)


def _safety_preds(res: Results, cache: CellCache, rows: list[Row], cond: str, fold: str) -> list:
    preds = []
    for row in rows:
        key = CellKey(row.estimator, row.variant, 0 if row.neural else None, cond, fold)
        fp = cache.fig_path(key)
        if key in res.cells and fp.is_file():
            with np.load(fp, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            if "radius" in arrays:
                preds.append((row.label + (" (seed 0)" if row.neural else ""), arrays))
    return preds


def _r_max_points(res: Results, rows: list[Row], cond: str) -> dict[str, list[tuple[float, dict]]]:
    """Per row, seed 0's (or the classical row's) r_max sweep on the figure condition, first fold."""
    points = {}
    for row in rows:
        blocks = res.safety(row, 0 if row.neural else None, [cond])
        sweep = next((b["r_max_sweep"] for b in blocks if "r_max_sweep" in b), None)
        if sweep is not None:
            label = row.label + (" (seed 0)" if row.neural else "")
            points[label] = [(r, sweep[str(float(r))]) for r in R_MAX_SWEEP_MM]
    return points


def write_all(
    res: Results, split: Split, out: Path, prop: Row | None, base: Row | None,
    safety_rows: list[Row] | None = None,
) -> dict[str, Path | None]:
    """Every figure the report links; a figure whose inputs are missing is skipped (None)."""
    fig_dir = out / "figures"
    paths: dict[str, Path | None] = {}
    cond = res.p.figure_condition
    paths["fig2"] = fig2_loss_channel(split, cond, fig_dir / "fig2_loss_channel.png")
    cache = CellCache(out / "cells")
    fold = res.planned[0].fold if res.planned else "protocol"
    preds = []
    for row in [r for r in (prop, base) if r is not None]:
        key = CellKey(row.estimator, row.variant, 0 if row.neural else None, cond, fold)
        fp = cache.fig_path(key)
        if key in res.cells and fp.is_file():
            with np.load(fp, allow_pickle=False) as z:
                preds.append((row.label + (" (seed 0)" if row.neural else ""), {k: z[k] for k in z.files}))
    paths["fig4"] = fig4_predictions(preds, cond, fig_dir / "fig4_predictions.png") if preds else None
    paths["gap"] = fig_error_vs_gap(res, fig_dir / "error_vs_gap.png")
    paths["playout"] = fig_playout(res, fig_dir / "playout_delay.png")
    rows = (safety_rows or [])[:2]  # the default estimator and the proposed model: two panels stay legible
    spreds = _safety_preds(res, cache, rows, cond, fold)
    paths["safety_burst"] = fig_safety_burst(spreds, cond, fig_dir / "safety_burst.png") if spreds else None
    points = _r_max_points(res, safety_rows or [], cond)
    paths["safety_r_max"] = fig_r_max(points, cond, fig_dir / "safety_r_max.png") if points else None
    return paths


def fig_combination_weights(ticks: np.ndarray, weights: np.ndarray, names: list[str], received: np.ndarray,
                            horizon: int, path: Path, rate_hz: float = FRAME_RATE_HZ) -> Path:
    """The combination's weights in force at each tick (the bin of that tick's k), one line per candidate,
    over a burst.

    ``weights`` is (n_ticks, J) for candidates ``names`` (the first is the neural one); lost ticks are
    shaded, and the tick where the burst passes the neural horizon is marked.
    """
    fig, ax = plt.subplots(figsize=(9, 3.6))
    _shade_lost(ax, received, t0=int(ticks[0]))
    for j, name in enumerate(names):
        ax.step(ticks, weights[:, j], where="mid", label=name, color=COLORS.get(name, "#d62728"),
                lw=2.2 if j == 0 else 1.3, ls="-" if j == 0 else "--")
    starts, lengths = runs(~np.asarray(received, bool))
    for a, n in zip(starts, lengths, strict=True):
        if n > horizon:
            ax.axvline(ticks[0] + a + horizon, color="k", ls=":", lw=1.2, label=f"k = H = {horizon}")
    ax.set_xlabel(tick_label({"rate_hz": rate_hz}))
    ax.set_ylabel("weight")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("combined: candidate weights over a b2 burst (bin of k at each tick)")
    ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8)
    return _save(fig, Path(path))
