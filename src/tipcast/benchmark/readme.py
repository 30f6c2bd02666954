"""README's results tables, rendered from committed result files — never typed by hand.

README.md marks each generated block with ``<!-- results:NAME -->`` … ``<!-- /results:NAME -->``; NAME says
which renderer fills it and from which file under ``docs/results/``. ``tipcast readme`` (or
``render_readme``) rewrites every block; ``tests/test_readme.py`` fails when README differs from what the
committed files render, so a number in a results table can only change by committing the result behind it.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

from tipcast.benchmark.tables import fmt, markdown

BLOCK = re.compile(r"(<!-- results:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /results:(?P=name) -->)", re.S)


def _rows_by(results: list[dict]) -> tuple[list[str], list[str], dict[tuple[str, str], dict]]:
    estimators = list(dict.fromkeys(r["estimator"] for r in results))
    conditions = list(dict.fromkeys(r["condition"] for r in results))
    return estimators, conditions, {(r["estimator"], r["condition"]): r for r in results}


def evaluate_table(path: Path) -> str:
    """Estimators × conditions RMSE (mm) on lost steps, plus measured and analytic loss rates, from the
    ``results.json`` a ``tipcast evaluate --out DIR`` run writes."""
    d = json.loads(path.read_text())
    estimators, conditions, cell = _rows_by(d["results"])
    rows = [[e, *(fmt(cell[e, c]["rmse_lost_mm"], 2) for c in conditions)] for e in estimators]
    first = {c: cell[estimators[0], c] for c in conditions}
    rows.append(["measured loss rate (%)", *(fmt(100 * first[c]["loss_rate"], 1) for c in conditions)])
    rows.append(["analytic loss rate (%)", *(fmt(None if first[c]["loss_rate_analytic"] is None
                                                 else 100 * first[c]["loss_rate_analytic"], 1)
                                             for c in conditions)])
    cmd = d.get("command", "")
    return f"From `docs/results/{path.parent.name}/{path.name}` (`{cmd}`):\n\n" + markdown(
        ["estimator", *conditions], rows)


#: block name -> (renderer, file under docs/results/)
BLOCKS: dict[str, tuple[Callable[[Path], str], str]] = {
    "baselines": (evaluate_table, "baselines/results.json"),
}


def render_readme(readme: Path, root: Path | None = None) -> str:
    """README's text with every marked block re-rendered from ``root/docs/results``."""
    root = readme.parent if root is None else root
    text = readme.read_text()

    def fill(m: re.Match) -> str:
        name = m["name"]
        if name not in BLOCKS:
            raise ValueError(f"{readme}: unknown results block {name!r}; known: {sorted(BLOCKS)}")
        render, rel = BLOCKS[name]
        return m.group(1) + render(root / "docs" / "results" / rel).rstrip() + "\n" + m.group(4)

    return BLOCK.sub(fill, text)
