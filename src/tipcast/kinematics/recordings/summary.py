"""``tipcast inspect``: what a recording or an imported dataset holds, and a figure of one trial."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from tipcast.kinematics.schema import field as column_slice
from tipcast.kinematics.trial import Trial

MAX_NOTES = 10


def segment_positions(segments: list) -> tuple[dict[str, np.ndarray], int]:
    """(block -> all PSM/master positions of the grid segments, ticks): what ``summary_lines`` needs,
    without building 76-column frames (an hour at 1 kHz would be 2 GB of them)."""
    blocks: dict[str, list[np.ndarray]] = {}
    for seg in segments:
        for (block, name), values in seg.columns.items():
            if name == "position":
                blocks.setdefault(block, []).append(values)
    return {b: np.concatenate(v) for b, v in blocks.items()}, sum(len(s.t) for s in segments)


def dataset_positions(root: Path, manifest: dict[str, Any]) -> tuple[dict[str, np.ndarray], int]:
    """The same for an imported dataset, reading only the position columns of its trial files."""
    blocks: dict[str, list[np.ndarray]] = {}
    ticks = 0
    for entry in manifest["trials"]:
        path = root / entry["file"]
        names = pq.read_schema(path).names
        wanted = [n for n in names if ".position." in n]
        table = pq.read_table(path, columns=wanted)
        ticks += table.num_rows
        for block in sorted({n.split(".")[0] for n in wanted}):
            cols = [f"{block}.position.{c}" for c in "xyz"]
            blocks.setdefault(block, []).append(np.column_stack([table.column(c).to_numpy() for c in cols]))
    return {b: np.concatenate(v) for b, v in blocks.items()}, ticks


def summary_lines(manifest: dict[str, Any], positions: dict[str, np.ndarray], ticks: int) -> list[str]:
    """A plain-text summary: trials, users, duration, rate and jitter, pauses, per-arm ranges, problems."""
    rate = float(manifest["rate_hz"])
    per_trial = manifest.get("per_trial", [])
    lines = [
        f"source: {manifest.get('source', {}).get('path', '?')}",
        f"trials: {len({e['trial'] for e in manifest['trials']})} ({len(manifest['trials'])} segments "
        f"between pauses); users: {', '.join(u or '?' for u in manifest['users'])}; "
        f"tasks: {', '.join(manifest['tasks'])}",
        f"duration: {ticks / rate:.1f} s on the grid ({ticks} ticks)",
    ]
    if per_trial:
        med = np.array([r["interval_median_s"] for r in per_trial])
        std = np.array([r["interval_std_s"] for r in per_trial])
        lines.append(f"rate: {rate:g} Hz (tick {1e3 / rate:.4g} ms); sample interval median "
                     f"{1e3 * np.median(med):.4g} ms, jitter (std) {1e3 * np.max(std):.3g} ms at most "
                     f"({100 * np.max(std) * rate:.2g} % of a tick)")
    else:
        lines.append(f"rate: {rate:g} Hz")
    pauses = manifest.get("pauses", [])
    total = sum(p["end_s"] - p["start_s"] for p in pauses)
    lines.append(f"pauses: {len(pauses)} longer than {manifest.get('pause_s', 0):g} s, {total:.1f} s in all")
    for block, arm in sorted((b, a) for a, b in manifest.get("arms", {}).items()):
        if block not in positions:
            continue
        pos = positions[block] * 1e3
        lo, hi = pos.min(axis=0), pos.max(axis=0)
        ranges = ", ".join(f"{c} {a:.1f}..{b:.1f}" for c, a, b in zip("xyz", lo, hi, strict=True))
        lines.append(f"arm {arm} -> {block}: position (mm) {ranges}")
    if manifest.get("derived"):
        lines.append(f"derived: {', '.join(manifest['derived'])} (causal backward difference)")
    prob = manifest.get("problems", {})
    kinds = ("reordered", "duplicates", "dropped_segments")
    found = [f"{prob.get(k, 0)} {k.replace('_', ' ')}" for k in kinds if prob.get(k)]
    lines.append("problems: " + ("; ".join(found) if found else "none"))
    notes = prob.get("notes", [])
    lines += [f"  note: {n}" for n in notes[:MAX_NOTES]]
    if len(notes) > MAX_NOTES:
        lines.append(f"  ... and {len(notes) - MAX_NOTES} more notes (manifest.json: problems.notes)")
    return lines


def plot_trial(trials: list[Trial], manifest: dict[str, Any], trial: str | None, path: Path) -> str:
    """A figure of one trial's PSM positions over time (its segments; gaps are the pauses). Returns the
    trial plotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    entries = {e["name"]: e for e in manifest["trials"]}
    name = trial or entries[trials[0].name]["trial"]
    segs = [t for t in trials if entries[t.name]["trial"] == name]
    if not segs:
        known = sorted({e["trial"] for e in entries.values()})
        raise ValueError(f"no trial {name!r}; trials: {', '.join(known)}")
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for ax, block in zip(axes, ("psm_left", "psm_right"), strict=True):
        for seg in segs:
            t = entries[seg.name]["t0_s"] + np.arange(len(seg)) / seg.rate_hz
            pos = seg.frames[:, column_slice(block, "position")] * 1e3
            for j, c in enumerate("xyz"):
                ax.plot(t, pos[:, j], color=f"C{j}", lw=0.8, label=c if seg is segs[0] else None)
        ax.set_ylabel(f"{block} (mm)")
        ax.legend(loc="upper right")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"{name}: {len(segs)} segment(s) at {segs[0].rate_hz:g} Hz")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return name
