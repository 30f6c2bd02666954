"""The study's Fig. 2 analogue: a loss pattern above the original and corrupted PSM tool-tip x/y/z."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tipcast.io import save_figure
from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream, runs

AXES = ("x", "y", "z")


def plot_loss_figure(stream: ReceivedStream, path: Path | str, steps: int = 1000, title: str = "") -> Path:
    """Draw the loss pattern of ``stream`` over its first ``steps`` ticks above the left PSM's x, y, z.

    Original positions are drawn as lines, the corrupted stream as the receiver has it (a lost packet
    is all zeros); loss intervals are shaded grey. Positions in mm, time in steps at the trial's rate. Written
    atomically (tmp file, then rename).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = min(steps, len(stream))
    t = np.arange(n)
    lost = ~stream.received[:n]
    cols = SCHEMA.psm_position  # [left xyz, right xyz]
    original = stream.trial.frames[:n, cols][:, :3] * 1000.0
    corrupted = stream.observed[:n, cols][:, :3] * 1000.0
    starts, lengths = runs(lost)

    fig, axes = plt.subplots(4, 1, figsize=(11, 8.5), sharex=True,
                             gridspec_kw={"height_ratios": [0.6, 1, 1, 1]})
    ax = axes[0]
    # One bar per lost packet: bursts read as solid blocks, isolated losses as thin lines.
    ax.bar(t[lost], 1.0, width=1.0, color="black", lw=0)
    ax.set_yticks([])
    ax.set_ylabel("lost\npackets")
    ax.set_ylim(0, 1)
    title = title or f"{stream.trial.name}: condition {stream.condition}, seed {stream.seed}"
    ax.set_title(title, fontsize=11)
    ax.text(1.0, 1.02, f"{lost.mean():.1%} of {n} packets lost", transform=ax.transAxes, ha="right",
            va="bottom", fontsize=9)
    for i, axis in enumerate(AXES):
        ax = axes[i + 1]
        # The corrupted stream as dots (a line would join every lost zero to its neighbours).
        ax.plot(t, corrupted[:, i], ".", color="tab:red", ms=2.5, zorder=3,
                label="corrupted (as received; lost = 0)")
        ax.plot(t, original[:, i], color="tab:blue", lw=1.2, label="original")
        ax.set_ylabel(f"PSM left {axis} (mm)")
        ax.grid(alpha=0.3)
    for ax in axes:
        for a, n_lost in zip(starts, lengths, strict=True):
            ax.axvspan(a - 0.5, a + n_lost - 0.5, color="0.5", alpha=0.25, lw=0)
    axes[1].legend(loc="lower right", fontsize=8, ncol=2, framealpha=0.95, markerscale=3)
    rate = stream.trial.rate_hz
    axes[-1].set_xlabel(f"time step ({1e3 / rate:.4g} ms, {rate:g} Hz)")
    axes[-1].set_xlim(0, max(n - 1, 1))
    fig.tight_layout()

    return save_figure(fig, path, dpi=120)
