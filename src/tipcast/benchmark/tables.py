"""Pooling cells into the report's numbers, the one Markdown table renderer, and a small table type that
writes Markdown, CSV and JSON.

Pooling is exact, not a mean of cell numbers: a cell stores RMSE / z-MSE / z-MAE over its lost steps and
the step counts, so the pooled RMSE over several conditions (or folds) is sqrt(Σ n_c·rmse_c² / Σ n_c), i.e.
the RMSE over the union of their lost steps — what ``compute_metrics`` gives on all those streams at once.
Per-axis accuracy and R² need the spread of the truth over the pooled steps, which a cell does not keep, so
they are only reported per condition (Table II), never pooled.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tipcast.io import write_json, write_text
from tipcast.protocol.metrics import GAP_BINS


def _wsum(pairs: Sequence[tuple[float, int]]) -> tuple[float, int]:
    num, den = 0.0, 0
    for value, n in pairs:
        if n > 0 and value is not None and not math.isnan(value):
            num += n * value
            den += n
    return (num / den if den else float("nan")), den


def pool(metrics: Sequence[dict]) -> dict[str, Any]:
    """Pool ``evaluate`` result dicts (same estimator, several conditions / folds) over their steps."""
    lost = [m["lost_steps"] for m in metrics]
    mse_lost, n_lost = _wsum([(m["rmse_lost_mm"] ** 2, n) for m, n in zip(metrics, lost, strict=True)])
    mse_all, _ = _wsum([(m["rmse_all_mm"] ** 2, m["scored_steps"]) for m in metrics])
    z_mse, _ = _wsum([(m["z_mse"], n) for m, n in zip(metrics, lost, strict=True)])
    z_mae, _ = _wsum([(m["z_mae"], n) for m, n in zip(metrics, lost, strict=True)])
    by_gap = {}
    for label, _, _ in GAP_BINS:
        mse, n = _wsum(
            [(m["rmse_by_gap"][label]["rmse_mm"] ** 2, m["rmse_by_gap"][label]["steps"]) for m in metrics]
        )
        by_gap[label] = {"rmse_mm": math.sqrt(mse), "steps": n}
    return {
        "rmse_lost_mm": math.sqrt(mse_lost),
        "rmse_all_mm": math.sqrt(mse_all),
        "z_mse": z_mse,
        "z_mae": z_mae,
        "z_rmse": math.sqrt(z_mse),
        "lost_steps": n_lost,
        "rmse_by_gap": by_gap,
    }


def mean_std(values: Sequence[float]) -> tuple[float, float | None]:
    """Mean and sample std over seeds (std None for a single value: no spread to show)."""
    v = [x for x in values if x is not None and not math.isnan(x)]
    if not v:
        return float("nan"), None
    return float(np.mean(v)), (float(np.std(v, ddof=1)) if len(v) > 1 else None)


def fmt(x: float | None, digits: int = 3) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def fmt_pm(mean: float, std: float | None, digits: int = 3) -> str:
    return fmt(mean, digits) + ("" if std is None else f" ± {fmt(std, digits)}")


def markdown(columns: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """A Markdown table of already-formatted cells: a header row, a ``|---|`` rule, one line per row.

    The one renderer: ``tipcast evaluate``'s tables and the report's ``Table`` both go through it.
    """
    lines = [f"| {' | '.join(columns)} |", "|" + "---|" * len(columns)]
    lines += [f"| {' | '.join(r)} |" for r in rows]
    return "\n".join(lines)


@dataclass
class Table:
    """A titled table: Markdown for the report, CSV and JSON (raw values) for anyone re-using the numbers."""

    name: str  # file stem under DIR/tables/
    title: str
    columns: list[str]
    rows: list[list[str]] = field(default_factory=list)  # formatted cells, for Markdown
    raw: list[dict[str, Any]] = field(default_factory=list)  # unformatted values, for CSV / JSON
    note: str = ""

    def markdown(self) -> str:
        return markdown(self.columns, self.rows)

    def csv_text(self) -> str:
        buf = io.StringIO()
        keys = list(dict.fromkeys(k for r in self.raw for k in r))
        w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
        w.writeheader()
        for r in self.raw:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
        return buf.getvalue()

    def write(self, directory: Path | str) -> None:
        """``DIR/<name>.json`` (title, note, raw rows) and ``DIR/<name>.csv`` (raw rows), atomically."""
        directory = Path(directory)
        write_json(
            {"title": self.title, "note": self.note, "rows": self.raw}, directory / f"{self.name}.json"
        )
        write_text(self.csv_text(), directory / f"{self.name}.csv")
