"""README's results tables, rendered from committed result files — never typed by hand.

README.md marks each generated block with ``<!-- results:NAME -->`` … ``<!-- /results:NAME -->``; NAME says
which renderer fills it and from which file under ``docs/results/``. ``make readme`` (or
``render_readme``) rewrites every block; ``tests/test_readme.py`` fails when README differs from what the
committed files render, so a number in a results table can only change by committing the result behind it.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

from tipcast.benchmark.tables import fmt, markdown
from tipcast.benchmark.targets import LATENCY, target_rows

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


def _source(path: Path) -> str:
    """Where a benchmark table comes from: its file and the command (and code version) of the last run
    that computed cells in that benchmark directory (``runs.json``, beside ``tables/``)."""
    rel = f"docs/results/{path.parent.parent.name}/{path.parent.name}/{path.name}"
    log = path.parent.parent / "runs.json"
    runs = json.loads(log.read_text()) if log.is_file() else []
    if not runs:
        return f"From `{rel}`"
    last = runs[-1]
    return f"From `{rel}` (`{last['command']}`, code `{last['code']}`)"


def benchmark_table(path: Path, digits: int = 3) -> str:
    """One table of a committed ``tipcast benchmark`` report (``DIR/tables/NAME.json``): one row per raw
    row, every numeric column except the ``*_std`` ones, which become "± std" beside their mean."""
    d = json.loads(path.read_text())
    rows = d["rows"]
    cols = [k for k in rows[0] if not k.endswith("_std")]
    body = []
    for r in rows:
        line = []
        for k in cols:
            v = r.get(k)
            if isinstance(v, float):
                std = r.get(f"{k}_std")
                line.append(fmt(v, digits) + (f" ± {fmt(std, digits)}" if isinstance(std, float) else ""))
            else:
                line.append("—" if v is None else str(v))
        body.append(line)
    return f"{_source(path)} — {d['title']}:\n\n" + markdown(cols, body)


def coverage_table(path: Path) -> str:
    """The bound's coverage (%) and radius over the oracle's, estimator × condition, from a report's
    ``safety_coverage.json``."""
    d = json.loads(path.read_text())
    est = list(dict.fromkeys(r["estimator"] for r in d["rows"]))
    conds = list(dict.fromkeys(r["condition"] for r in d["rows"]))
    cell = {(r["estimator"], r["condition"]): r for r in d["rows"]}
    body = []
    for e in est:
        body.append([f"{e}: coverage %", *(fmt(cell[e, c]["coverage_lost_pct"], 1) for c in conds)])
        body.append([f"{e}: radius / oracle", *(fmt(cell[e, c]["radius_over_oracle"], 2) for c in conds)])
    return f"{_source(path)} — {d['title']}:\n\n" + markdown(["estimator", *conds], body)


def every_estimator_table(path: Path) -> str:
    """Every estimator's bound (coverage % per condition, worst radius / oracle, violations) from a report's
    ``safety_every_estimator.json``."""
    d = json.loads(path.read_text())
    conds = [k.removeprefix("coverage_").removesuffix("_pct") for k in d["rows"][0]
             if k.startswith("coverage_")]
    body = [[r["estimator"], *(fmt(r[f"coverage_{c}_pct"], 1) for c in conds),
             fmt(r["max_radius_over_oracle"], 2), str(int(r["limit_violations"]))] for r in d["rows"]]
    return f"{_source(path)} — {d['title']}:\n\n" + markdown(
        ["estimator", *(f"{c} %" for c in conds), "max radius / oracle", "violations"], body)


def evaluate_safety_table(path: Path) -> str:
    """Per estimator × condition: the bound's coverage (%), its radius over the oracle's and the governor's
    command / raw lost-step RMSE, from a ``tipcast evaluate --intervals --governor --json`` file."""
    d = json.loads(path.read_text())
    estimators, conditions, cell = _rows_by(d["results"])
    body = []
    for e in estimators:
        rows = [cell[e, c] for c in conditions]
        body.append([f"{e}: coverage %", *(fmt(100 * r["coverage_lost"], 1) for r in rows)])
        body.append([f"{e}: radius / oracle",
                     *(fmt(r["radius_mean_mm"] / r["oracle_radius_mm"], 2) for r in rows)])
        if all("cmd_rmse_lost_mm" in r for r in rows):
            body.append([f"{e}: command / raw lost RMSE",
                         *(fmt(r["cmd_rmse_lost_mm"] / r["raw_rmse_lost_mm"], 3) for r in rows)])
    rel = f"docs/results/{path.parent.name}/{path.name}"
    return (f"From `{rel}` (`{d.get('command', '')}`; test users, {d.get('traces')} traces):\n\n"
            + markdown(["estimator", *conditions], body))


def latency_table(path: Path) -> str:
    """Per-tick latency p50 / p99 (µs, wall clock and thread CPU, all ticks) per estimator, backend and path,
    from a ``tipcast bench-latency --json`` file."""
    d = json.loads(path.read_text())
    body = []
    for r in d["rows"]:
        wall, cpu = r["estimate_latency"]["all"], r["estimate_cpu"]["all"]
        path_label = "estimate" if r["path"] == "estimate" else "estimate + radius + governor"
        body.append([r["estimator"], r["backend"], path_label, fmt(wall["p50_us"], 0), fmt(wall["p99_us"], 0),
                     fmt(cpu["p99_us"], 0)])
    rel = f"docs/results/{path.parent.name}/{path.name}"
    cond = d["rows"][0]["condition"]
    return (f"From `{rel}` (`{d['command']}`, {d['threads']} thread(s), condition {cond}):"
            "\n\n" + markdown(["estimator", "backend", "path", "p50 µs", "p99 µs", "CPU p99 µs"], body))


def targets_block(results: Path) -> str:
    """Where the open issues' targets stand (``tipcast.benchmark.targets``), read off ``results``
    (``docs/results``): the full run, the cross-task run and the latency file."""
    runs = [_source(results / run / "tables" / "ratio_to_best_classical.json")
            for run in ("full", "cross-task")]
    lat = json.loads((results / LATENCY).read_text())["command"]
    return (f"{runs[0]} and the other tables beside it; {runs[1].removeprefix('From ')} and beside it; "
            f"`docs/results/{LATENCY}` (`{lat}`):\n\n"
            + markdown(["issue", "target", "measured", ""], target_rows(results)))


def peers_table(path: Path) -> str:
    """tipcast's default (``combined``, the committed full run) beside the best peer of each condition (the
    lowest lost-step RMSE among the K = 5 rows of ``docs/results/peers/rows.jsonl``), and their ratio."""
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    full = json.loads((path.parent.parent / "full/tables/rmse_lost_by_condition.json").read_text())["rows"]
    default = next(r for r in full if r["estimator"].startswith("combined"))
    conds = list(dict.fromkeys(r["condition"] for r in rows))
    best = {c: min((r for r in rows if r["condition"] == c and r["estimator"].startswith("peer-")
                    and r["traces"] >= 5), key=lambda r: r["rmse_lost_mm"]) for c in conds}
    body = [["tipcast default (combined)", *(fmt(default[c], 3) for c in conds)],
            ["best peer", *(fmt(best[c]["rmse_lost_mm"], 3) for c in conds)],
            ["which peer", *(best[c]["estimator"].removeprefix("peer-") for c in conds)],
            ["default / best peer", *(fmt(default[c] / best[c]["rmse_lost_mm"], 2) for c in conds)]]
    codes = ", ".join(sorted({r["code"] for r in rows}))
    return (f"From `docs/results/peers/{path.name}` (`python experiments/peers/run.py`, code {codes}) and "
            "`docs/results/full` — RMSE (mm) on lost steps, K = 5, same traces:\n\n"
            + markdown(["", *conds], body))


#: block name -> (renderer, file under docs/results/)
BLOCKS: dict[str, tuple[Callable[[Path], str], str]] = {
    "baselines": (evaluate_table, "baselines/results.json"),
    "full-rmse": (benchmark_table, "full/tables/rmse_lost_by_condition.json"),
    "full-ratios": (benchmark_table, "full/tables/ratio_to_best_classical.json"),
    "full-ablation": (benchmark_table, "full/tables/ablation.json"),
    "full-coverage": (coverage_table, "full/tables/safety_coverage.json"),
    "full-safety-every": (every_estimator_table, "full/tables/safety_every_estimator.json"),
    "latency": (latency_table, "combined/latency_kt_s0_deferred.json"),
    "latency-own": (latency_table, LATENCY),
    "pipeline-latency": (latency_table, "pipeline/latency.json"),
    "safety-own": (evaluate_safety_table, "safety/kt_eval_head_kt_s0.json"),
    "safety-own-classical": (evaluate_safety_table, "safety/kt_eval_own_classical.json"),
    "cross-task-ratios": (benchmark_table, "cross-task/tables/ratio_to_best_classical.json"),
    "louo-rmse": (benchmark_table, "louo/tables/rmse_lost_by_condition.json"),
    "louo-ratios": (benchmark_table, "louo/tables/ratio_to_best_classical.json"),
    "louo-folds": (benchmark_table, "louo/tables/ratio_by_fold.json"),
    "louo-coverage": (coverage_table, "louo/tables/safety_coverage.json"),
    "targets": (targets_block, "."),
    "peers": (peers_table, "peers/rows.jsonl"),
}


#: the documents with generated blocks, relative to the repository root
DOCUMENTS = ("README.md", "docs/RESULTS.md", "docs/RUNTIME.md")


def render_readme(readme: Path, root: Path | None = None) -> str:
    """A document's text (README.md or a page under docs/) with every marked block re-rendered from
    ``root/docs/results`` (``root``: the repository, by default the folder holding README.md)."""
    root = readme.parent if root is None else root
    text = readme.read_text()

    def fill(m: re.Match) -> str:
        name = m["name"]
        if name not in BLOCKS:
            raise ValueError(f"{readme}: unknown results block {name!r}; known: {sorted(BLOCKS)}")
        render, rel = BLOCKS[name]
        return m.group(1) + render(root / "docs" / "results" / rel).rstrip() + "\n" + m.group(4)

    return BLOCK.sub(fill, text)


def render_all(root: Path) -> list[Path]:
    """Rewrite every document of ``DOCUMENTS`` under ``root`` whose blocks are out of date; return those."""
    changed = []
    for rel in DOCUMENTS:
        path = root / rel
        text = render_readme(path, root)
        if text != path.read_text():
            path.write_text(text)
            changed.append(path)
    return changed


if __name__ == "__main__":  # ``make readme``: python -m tipcast.benchmark.readme [REPO]
    import sys

    repo = Path(sys.argv[1]) if len(sys.argv) > 1 else Path.cwd()
    for p in render_all(repo):
        print(f"re-rendered {p}")
