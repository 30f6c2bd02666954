"""The online combination ``combined`` vs the bare model and the classical estimators, paired, per task.

Selection (user C only; the candidate sets, η and γ re-selected per bin by ``fit`` on C's shadow samples):

    PYTHONPATH=src python benchmarks/combined.py --select --data ../shared/data/jigsaws \
        --runs /work/main/runs/kt_s0 --traces 3 --out runs/combined-select

Test (scored once, the selected default):

    PYTHONPATH=src python benchmarks/combined.py --data ../shared/data/jigsaws \
        --runs /work/main/runs/kt_s0,/work/main/runs/kt_s1,/work/main/runs/kt_s2 --out runs/combined

For each task (Knot_Tying, Needle_Passing) and each run (an Informer trained on Knot_Tying): the classical
estimators and candidates are fitted on the task's own training users (``fit_streams``), the combination's
loss scale, starting weights and η, γ on the task's validation user C (c1..c6, seed 0), and then every
estimator is scored with K traces per trial and condition — on the test users with seeds 0..K-1, or with
``--select`` on user C with seeds 1..K (not the weight-fitting seed 0) — all rows on the same streams.
Printed per task: every estimator's ratio to the best classical estimator of each condition (mean ± sd over
the runs), combined − bare model paired, and the issue's targets. ``--latency-only``: the per-tick ``step``
latency (one thread, every candidate running). ``--figure-only``: the weights over a b2 burst.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from tipcast.benchmark.figures import fig_combination_weights
from tipcast.estimators import make_estimator
from tipcast.estimators.combined import (
    CLASSICAL,
    DEFAULT_CLASSICAL,
    LEVELING,
    CombinedEstimator,
    combined_from_checkpoint,
)
from tipcast.estimators.hedge import combine_lost as _combine
from tipcast.estimators.hedge import discounted_losses as _losses
from tipcast.io import write_json
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.network.stream import runs as run_lengths
from tipcast.protocol.streams import fit_streams, make_streams

CONDS = ("c1", "c2", "c3", "c4", "c5", "c6", "b1", "b2", "b3")
#: candidate sets compared on user C (classical names beside the neural model)
CANDIDATE_SETS = {"all six": CLASSICAL, "leveling": LEVELING,
                  "leveling + velocity": (*LEVELING, "velocity"), "damped only": ("damped-velocity",)}
#: the issue's reference: today's default Informer on Knot_Tying, ratio to the best classical estimator
ISSUE_KT = dict(zip(CONDS, (0.85, 0.85, 0.88, 0.92, 0.93, 0.97, 1.00, 0.97, 0.98), strict=True))


def lost_mask(s) -> np.ndarray:
    return (~s.received) & (np.maximum.accumulate(np.where(s.received, 1, 0)) > 0)


def score(ces: dict[str, CombinedEstimator], classical: dict, trials, conds, seeds
          ) -> dict[str, dict[str, float]]:
    """{condition: {row: RMSE mm on the lost steps}}, every row on the same streams: each combination
    (``ces``, keyed by row name) and its candidates (the first one's only), and the ``classical`` ones."""
    out = {}
    for c in conds:
        sse: dict[str, float] = {}
        n = 0
        for s in make_streams(trials, c, seeds):
            lost = lost_mask(s)
            n += int(lost.sum())
            rows: dict[str, np.ndarray] = {}
            for i, (row, ce) in enumerate(ces.items()):
                every = ce.estimate_all(s)
                if i == 0:
                    rows.update({k: v for k, v in every.items() if k != ce.name})
                rows[row] = every[ce.name]
            rows.update({k: e.estimate(s) for k, e in classical.items() if k not in rows})
            for name, est in rows.items():
                sse[name] = sse.get(name, 0.0) + float(((est - s.truth)[lost] ** 2).sum())
        out[c] = {k: 1e3 * np.sqrt(v / (6 * max(n, 1))) for k, v in sse.items()}
        print(f"  {c}: " + ", ".join(f"{k} {v:.3f}" for k, v in out[c].items()), flush=True)
    return out


def ratios(rmse: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    """{row: {condition: RMSE / the best classical estimator's RMSE of that condition}}."""
    best = {c: min(rmse[c][n] for n in CLASSICAL) for c in rmse}
    return {r: {c: rmse[c][r] / best[c] for c in rmse} for r in rmse[next(iter(rmse))]}


def _pm(x: list[float]) -> str:
    return f"{np.mean(x):.3f}" if len(x) == 1 else f"{np.mean(x):.3f} ± {np.std(x, ddof=1):.3f}"


def ratio_table(title: str, per_run: list[dict], rows: list[str]) -> str:
    """Mean ± sd over the runs of each row's ratio to the best classical estimator."""
    rs = [ratios(p["rmse"]) for p in per_run]
    conds = list(per_run[0]["rmse"])
    best = [np.mean([min(p["rmse"][c][n] for n in CLASSICAL) for p in per_run]) for c in conds]
    lines = [f"### {title}", "", "| estimator | " + " | ".join(conds) + " |", "|---" * (len(conds) + 1) + "|",
             "| best classical (mm) | " + " | ".join(f"{b:.3f}" for b in best) + " |"]
    for r in rows:
        lines.append(f"| {r} | " + " | ".join(_pm([x[r][c] for x in rs]) for c in conds) + " |")
    return "\n".join(lines)


def paired_table(title: str, per_run: list[dict], neural: str, rows: list[str], task: str) -> str:
    """Each row − the bare model (ratio points, paired per run), and where the issue's targets stand."""
    rs = [ratios(p["rmse"]) for p in per_run]
    conds = list(per_run[0]["rmse"])
    lines = [f"### {title}", "", "| | " + " | ".join(conds) + " |", "|---" * (len(conds) + 1) + "|"]
    for r in rows:
        lines.append(f"| {r} − {neural} | " + " | ".join(
            _pm([x[r][c] - x[neural][c] for x in rs]) for c in conds) + " |")
    head = rows[0]
    if task.startswith("Knot_Tying"):
        ok = [max(x[head][c] - x[neural][c] for x in rs) <= 0.01 for c in conds]
        lines.append(f"| {head} ≤ {neural} + 0.01 (every run) | " + " | ".join("yes" if o else "**no**"
                                                                          for o in ok) + " |")
        lines.append(f"| {head} − issue's reference | " + " | ".join(
            _pm([x[head][c] - ISSUE_KT[c] for x in rs]) for c in conds) + " |")
    else:
        lim = {c: 0.90 if c in ("c1", "c2", "c3") else 1.00 for c in conds}
        ok = [max(x[head][c] for x in rs) <= lim[c] for c in conds]
        lines.append(f"| target ({head} ratio ≤) | " + " | ".join(f"{lim[c]:.2f}" for c in conds) + " |")
        lines.append("| met (every run) | " + " | ".join("yes" if o else "**no**" for o in ok) + " |")
    return "\n".join(lines)


def print_tables(task: str, per_run: list[dict], rows: list[str]) -> None:
    neural = per_run[0]["neural"]
    n = len(per_run)
    print(ratio_table(f"{task}: ratio to the best classical estimator, mean ± sd over {n} run(s)", per_run,
                      [neural, *rows, *CLASSICAL]))
    print()
    print(paired_table(f"{task}: paired with the bare model ({n} run(s))", per_run, neural, rows, task))
    print()


def latency(ce: CombinedEstimator, stream, ticks: int = 1500) -> dict[str, float]:
    """Per-tick ``step`` time (ms); ``prepare`` runs between ticks, outside the timed call. Wall time and
    this thread's CPU time (the machine is shared: wall time includes being descheduled)."""
    ce.reset()
    wall, cpu = [], []
    for t in range(min(ticks, len(stream))):
        frame = stream.observed_frame(t)
        t0, c0 = time.perf_counter(), time.thread_time()
        ce.step(frame, stream.features[t])
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        ce.prepare()
    w, c = 1e3 * np.array(wall), 1e3 * np.array(cpu)
    return {"p50_ms": float(np.percentile(w, 50)), "p99_ms": float(np.percentile(w, 99)),
            "max_ms": float(w.max()), "cpu_p50_ms": float(np.percentile(c, 50)),
            "cpu_p99_ms": float(np.percentile(c, 99)), "ticks": len(w)}


def weights_figure(ce: CombinedEstimator, test, path: Path) -> Path:
    """The weights in force over the longest outage of the first b2 trace (of the first test trial)."""
    s = make_streams(test[:1], "b2", [0])[0]
    w = ce.weights(s)  # (T, n_bins, J)
    starts, lengths = run_lengths(~s.received)
    i = int(np.argmax(lengths))
    a, n = int(starts[i]), int(lengths[i])
    t0, t1 = max(a - 10, 0), min(a + n + 10, len(s))
    k = np.arange(t0, t1) - np.maximum.accumulate(np.where(s.received, np.arange(len(s)), -1))[t0:t1]
    bin_of = np.zeros(ce.k_max + 1, dtype=int)
    for b, (lo, hi) in enumerate(ce.bins_):
        bin_of[lo:hi + 1] = b
    used = w[np.arange(t0, t1), bin_of[np.clip(k, 0, ce.k_max)]]  # the bin each tick's estimate uses
    far = k > ce.k_max  # past k_max only the saturating candidates keep weight (as the estimate does)
    used[far] = used[far] * ce.bounded_
    used[far] /= used[far].sum(axis=1, keepdims=True)
    return fig_combination_weights(np.arange(t0, t1), used, list(ce.names_), s.received[t0:t1],
                                   horizon=ce.candidates_[0].feature_config.horizon, path=path)


#: (η, γ) settings scored on user C by ``--grid``: None = the per-bin values ``fit`` chose (shadow SSE)
GRID_ETA = (None, 0.3, 1.0, 3.0, 10.0)
GRID_DISCOUNT = (None, 0.99, 0.997, 0.999)


def grid(a: argparse.Namespace, run: Path) -> dict:
    """On each task's user C (seeds 1..K, every condition): the combination's lost-step RMSE over the bare
    model's for each candidate set × (η, γ), from one pass of the costly part (``_pieces``: the candidates'
    estimates and shadow samples do not depend on η, γ). The gate's clip is left out (C stays in the box)."""
    conds = [c for c in a.conditions.split(",") if c]
    out: dict = {}
    for task in [t for t in a.tasks.split(",") if t]:
        split = split_by_user(load_or_synthesize(a.data, task))
        train, val = fit_streams(split.train), fit_streams(split.val)
        for name in ("leveling", "damped only"):
            ce = combined_from_checkpoint(str(run), classical=CANDIDATE_SETS[name], discount=None)
            ce.fit(train, weight_streams=val)
            nb = len(ce.bins_)
            sse: dict = {}
            for c in conds:
                for s in make_streams(split.val, c, range(1, a.traces + 1)):
                    pc = ce._pieces(ce.__dict__, s)
                    key = (c, "bare")
                    sse[key] = sse.get(key, 0.0) + float(((pc["outs"][:, 0] - pc["truth"]) ** 2).sum())
                    for g in GRID_DISCOUNT:
                        gv = ce.discount_ if g is None else np.full(nb, g)
                        L = _losses(pc, ce.scale2_, ce.init_state_, gv)
                        for e in GRID_ETA:
                            ev = ce.eta_ if e is None else np.full(nb, e)
                            est = _combine(pc, ce.scale2_, ce.init_state_, ev, gv, ce.bounded_, L=L)
                            key = (c, f"{name} η={e or 'fit'} γ={g or 'fit'}")
                            sse[key] = sse.get(key, 0.0) + float(((est - pc["truth"]) ** 2).sum())
            rows = sorted({k[1] for k in sse} - {"bare"})
            for r in rows:
                out.setdefault(r, {})[task] = {c: float(np.sqrt(sse[(c, r)] / sse[(c, "bare")]))
                                               for c in conds}
        print(f"{task}: done", flush=True)
        _grid_table(out, conds)
    return out


def _grid_table(out: dict, conds: list[str]) -> None:
    tasks = list(next(iter(out.values())))
    head = [f"{t[:2]} {c}" for t in tasks for c in conds]
    print("| setting (user C, RMSE ratio to the bare model) | worst | " + " | ".join(head) + " |")
    print("|---" * (len(head) + 2) + "|")
    for r, v in sorted(out.items(), key=lambda kv: max(x for t in kv[1].values() for x in t.values())):
        vals = [v[t][c] for t in tasks for c in conds]
        print(f"| {r} | {max(vals):.3f} | " + " | ".join(f"{x:.3f}" for x in vals) + " |")
    print(flush=True)


def run_task(task: str, a: argparse.Namespace, run_dirs: list[Path], report: dict) -> list[dict]:
    """Fit and score every run on one task; the rows' RMSE per run."""
    conds = [c for c in a.conditions.split(",") if c]
    split = split_by_user(load_or_synthesize(a.data, task))
    train, val = fit_streams(split.train), fit_streams(split.val)
    trials, seeds = (split.val, range(1, a.traces + 1)) if a.select else (split.test, range(a.traces))
    classical = {n: make_estimator(n).fit(train) for n in CLASSICAL}
    sets = CANDIDATE_SETS if a.select else {"combined": DEFAULT_CLASSICAL}
    # the selection ran with γ chosen per bin (the grid's "fit"); the test scores the defaults
    extra = {"discount": None} if a.select else {}
    per_run = []
    for r in run_dirs:
        t0 = time.perf_counter()
        ces = {name: combined_from_checkpoint(str(r), classical=cs, **extra).fit(train, weight_streams=val)
               for name, cs in sets.items()}
        first = next(iter(ces.values()))
        fits = "; ".join(f"{k}: eta {c.eta_.tolist()}, discount {c.discount_.tolist()}"
                         for k, c in ces.items())
        print(f"{task} {r.name}: fitted in {time.perf_counter() - t0:.0f} s; {fits}", flush=True)
        per_run.append({"run": str(r), "neural": first.names_[0],
                        "eta": {k: c.eta_.tolist() for k, c in ces.items()},
                        "discount": {k: c.discount_.tolist() for k, c in ces.items()},
                        "rmse": score(ces, classical, trials, conds, seeds)})
        partial = {**report, "tasks": {**report["tasks"], task: {"per_run": per_run}}}
        write_json(partial, a.out / "combined.json")
    print_tables(task + (" (user C, selection)" if a.select else ""), per_run, list(sets))
    return per_run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--tasks", default="Knot_Tying,Needle_Passing")
    ap.add_argument("--runs", default="", help="comma-separated run directories (best.pt)")
    ap.add_argument("--traces", type=int, default=5)
    ap.add_argument("--conditions", default=",".join(CONDS))
    ap.add_argument("--select", action="store_true", help="score the candidate sets on user C (seeds 1..K)")
    ap.add_argument("--figure", type=Path, default=Path("docs/figures/combined_weights_b2.png"))
    ap.add_argument("--out", type=Path, default=Path("runs/combined"))
    ap.add_argument("--merge", default="", help="comma-separated combined.json files: only print them")
    ap.add_argument("--latency-only", action="store_true",
                    help="only the step latency (candidates fitted on 3 training trials: same cost per tick)")
    ap.add_argument("--grid", action="store_true", help="user C: candidate sets × (η, γ), first run")
    ap.add_argument("--figure-only", action="store_true", help="only the weights figure (first run)")
    a = ap.parse_args()
    torch.set_num_threads(1)
    run_dirs = [Path(r) for r in a.runs.split(",") if (Path(r) / "best.pt").is_file()]
    if a.grid:
        write_json(grid(a, run_dirs[0]), a.out / "grid.json")
        return
    if a.merge:
        reports = [json.loads(Path(f).read_text()) for f in a.merge.split(",")]
        for task in dict.fromkeys(t for r in reports for t in r["tasks"]):
            per_run = [p for r in reports for p in r["tasks"].get(task, {}).get("per_run", [])]
            print_tables(task, per_run, [k for k in per_run[0]["eta"]])
        return
    if a.latency_only or a.figure_only:
        split = split_by_user(load_or_synthesize(a.data, "Knot_Tying"))
        train = fit_streams(split.train if a.figure_only else split.train[:3])
        val = fit_streams(split.val if a.figure_only else split.val[:1])
        sets = {"combined": DEFAULT_CLASSICAL} if a.figure_only else {"combined": DEFAULT_CLASSICAL,
                                                                       "all six": CLASSICAL}
        for name, cs in sets.items():
            ce = combined_from_checkpoint(str(run_dirs[0]), classical=cs).fit(train, weight_streams=val)
            if a.figure_only:
                print("figure:", weights_figure(ce, split.test, a.figure))
                continue
            for c in ("c3", "b2"):
                print(name, c, latency(ce, make_streams(split.test[:1], c, [0])[0], ticks=3000), flush=True)
        return
    print("runs:", ", ".join(map(str, run_dirs)))
    report: dict = {"runs": [str(r) for r in run_dirs], "traces": a.traces, "select": a.select, "tasks": {}}
    for task in [t for t in a.tasks.split(",") if t]:
        report["tasks"][task] = {"per_run": run_task(task, a, run_dirs, report)}
        write_json(report, a.out / "combined.json")


if __name__ == "__main__":
    main()
