"""The finished cells of one benchmark, indexed by estimator row, seed and condition (what the tables read).

``Results`` only looks cells up and pools them (``tables.pool``); the tables themselves are in
``report_tables``, their rendering in ``report``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from tipcast.benchmark.grid import BASE, PRIOR, BenchmarkConfig, CellKey
from tipcast.benchmark.profiles import COMBINED, PROPOSED
from tipcast.benchmark.tables import mean_std, pool


@dataclass(frozen=True)
class Row:
    """One estimator line: a classical estimator, a neural model, or an ablation variant of the Informer."""

    estimator: str
    variant: str
    label: str
    neural: bool


class Results:
    """The finished cells of one benchmark, indexed for the tables."""

    def __init__(self, cfg: BenchmarkConfig, cells: dict[CellKey, dict], planned: Sequence[CellKey]) -> None:
        self.cfg = cfg
        self.p = cfg.profile
        self.cells = cells
        self.planned = list(planned)
        self.missing = [k for k in planned if k not in cells]
        self.rows = [Row(e, BASE, e, False) for e in self.p.classical]
        self.rows += [Row(m, BASE, m, True) for m in self.p.neural]
        if self.p.scores_combined:
            self.rows.append(Row(COMBINED, BASE, f"{COMBINED} ({PROPOSED} + damped velocity, online)", True))
        self.ablation_rows = [Row(PROPOSED, a.name, a.label, True) for a in self.p.ablations]
        if self.p.ablations:
            self.ablation_rows.append(
                Row(
                    PROPOSED,
                    PRIOR,
                    "prior alone: the Informer's own damped-velocity prior "
                    "(g, τ from its checkpoint), no network",
                    True,
                )
            )
        self.study = [c for c in self.p.conditions if not c.startswith("b")]
        self.burst = [c for c in self.p.conditions if c.startswith("b")]

    def metrics(
        self, row: Row, seed: int | None, conditions: Sequence[str], playout: int | None = None
    ) -> list[dict]:
        out = []
        for k, c in self.cells.items():
            if (k.estimator, k.variant, k.seed, k.condition in conditions) == (
                row.estimator,
                row.variant,
                seed,
                True,
            ):
                out.append(c["metrics"] if playout is None else c["playout"][str(playout)])
        return out

    def safety(self, row: Row, seed: int | None, conditions: Sequence[str]) -> list[dict]:
        """The ``safety`` blocks (bound and governor, ``grid.run_cell``) of the row's finished cells of
        ``seed`` over ``conditions``, every fold; cells without one are left out."""
        return [c["safety"] for k, c in self.cells.items()
                if (k.estimator, k.variant, k.seed) == (row.estimator, row.variant, seed)
                and k.condition in conditions and "safety" in c]

    def seeds(self, row: Row) -> list[int | None]:
        return sorted(
            {k.seed for k in self.cells if (k.estimator, k.variant) == (row.estimator, row.variant)},
            key=lambda s: -1 if s is None else s,
        )

    def complete(self, row: Row, seed: int | None, conditions: Sequence[str]) -> bool:
        n_folds = len({k.fold for k in self.planned})
        return len(self.metrics(row, seed, conditions)) == len(conditions) * n_folds

    def pooled(
        self,
        row: Row,
        conditions: Sequence[str],
        playout: int | None = None,
        seeds: Sequence[int] | None = None,
    ) -> list[dict]:
        """One pooled dict per seed (of ``seeds``, default all) whose cells over ``conditions`` (all folds)
        are all finished."""
        return [
            pool(self.metrics(row, s, conditions, playout))
            for s in self.seeds(row)
            if self.complete(row, s, conditions) and (seeds is None or s is None or s in seeds)
        ]

    def stat(
        self,
        row: Row,
        conditions: Sequence[str],
        key: str,
        playout: int | None = None,
        seeds: Sequence[int] | None = None,
    ) -> tuple[float, float | None, int]:
        vals = [p[key] for p in self.pooled(row, conditions, playout, seeds)]
        m, s = mean_std(vals)
        return m, s, len(vals)

    def best_baseline(self) -> Row | None:
        """The estimator with the lowest RMSE on lost steps pooled over every condition, other than the
        Informer and its combination."""
        cands = [
            (self.stat(r, self.p.conditions, "rmse_lost_mm")[0], r)
            for r in self.rows
            if r.estimator not in (PROPOSED, COMBINED)
        ]
        cands = [(v, r) for v, r in cands if not math.isnan(v)]
        return min(cands, key=lambda x: x[0])[1] if cands else None

    def proposed(self) -> Row | None:
        return next((r for r in self.rows if r.estimator == PROPOSED), None)



def condition_sets(res: Results) -> list[tuple[str, list[str]]]:
    """The condition sets pooled apart: the study's (c*) and the burst-stress ones (b*)."""
    sets = [("c1–c6", res.study), ("b1–b3", res.burst)]
    return [(n, c) for n, c in sets if c]
