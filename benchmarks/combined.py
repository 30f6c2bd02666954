"""The online combination ``combined`` vs the bare model and the classical estimators, paired, per task.

    PYTHONPATH=src python benchmarks/combined.py --data ../shared/data/jigsaws \
        --runs /tmp/w2runs/kt_s0,/tmp/w2runs/kt_s1,/tmp/w2runs/kt_s2 --out runs/combined

For each task (Knot_Tying, Needle_Passing) and each run (an Informer trained on Knot_Tying): the classical
candidates are fitted on the task's own training users (``fit_streams``), the combination's loss scale,
starting weights and η, γ on the task's validation user C (c1..c6, seed 0), and then every estimator is
scored on the task's test users with K traces per trial and condition (seeds 0..K-1) — all rows from one
pass over the same streams (``CombinedEstimator.estimate_all``). Printed per task: RMSE mm on lost steps
(mean over runs) and every estimator's ratio to the best classical estimator of each condition. Also: the
per-tick ``step`` latency (p50 / p99, one thread, every candidate running, ``prepare`` between ticks as the
live loop calls it) and a figure of the weights over a b2 burst (docs/figures/combined_weights_b2.png).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from tipcast.benchmark.figures import fig_combination_weights
from tipcast.estimators.combined import CLASSICAL, CombinedEstimator, combined_from_checkpoint
from tipcast.io import write_json
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.network.stream import runs as run_lengths
from tipcast.protocol.streams import fit_streams, make_streams

CONDS = ("c1", "c2", "c3", "c4", "c5", "c6", "b1", "b2", "b3")


def score(ce: CombinedEstimator, test, conds, traces: int) -> dict[str, dict[str, float]]:
    """{condition: {estimator: RMSE mm on the lost steps}}, every estimator on the same streams."""
    out = {}
    for c in conds:
        sse: dict[str, float] = {}
        n = 0
        for s in make_streams(test, c, range(traces)):
            lost = (~s.received) & (np.maximum.accumulate(np.where(s.received, 1, 0)) > 0)
            n += int(lost.sum())
            for name, est in ce.estimate_all(s).items():
                sse[name] = sse.get(name, 0.0) + float(((est - s.truth)[lost] ** 2).sum())
        out[c] = {k: 1e3 * np.sqrt(v / (6 * max(n, 1))) for k, v in sse.items()}
        print(f"  {c}: " + ", ".join(f"{k} {v:.3f}" for k, v in out[c].items()), flush=True)
    return out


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


def ratio_table(task: str, rmse: dict[str, dict[str, float]], rows: list[str]) -> str:
    conds = list(rmse)
    best = {c: min(rmse[c][n] for n in CLASSICAL) for c in conds}
    lines = [f"### {task}: ratio to the best classical estimator of each condition (RMSE lost steps)", "",
             "| estimator | " + " | ".join(conds) + " |", "|---" * (len(conds) + 1) + "|"]
    lines.append("| best classical (mm) | " + " | ".join(f"{best[c]:.3f}" for c in conds) + " |")
    for r in rows:
        lines.append(f"| {r} | " + " | ".join(f"{rmse[c][r] / best[c]:.3f}" for c in conds) + " |")
    return "\n".join(lines)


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


def print_tables(task: str, per_run: list[dict]) -> None:
    """The mean over runs (every estimator) and each run's model vs combined."""
    conds = list(per_run[0]["rmse"])
    rows = list(per_run[0]["rmse"][conds[0]])
    mean = {c: {n: float(np.mean([p["rmse"][c][n] for p in per_run])) for n in rows} for c in conds}
    neural = rows[0]
    title = f"{task}, mean RMSE over {len(per_run)} run(s)"
    print(ratio_table(title, mean, [neural, "combined", *CLASSICAL]))
    for p in per_run:
        print(ratio_table(f"{task} {Path(p['run']).name}", p["rmse"], [neural, "combined"]))


def merge(files: list[Path]) -> None:
    """Print the tables of several ``combined.json`` (one run each, e.g. run in parallel) pooled."""
    reports = [json.loads(f.read_text()) for f in files]
    for task in dict.fromkeys(t for r in reports for t in r["tasks"]):
        per_run = [p for r in reports for p in r["tasks"].get(task, {}).get("per_run", [])]
        print_tables(task, per_run)
    for r in reports:
        if "latency" in r:
            print("step latency:", r["latency"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--tasks", default="Knot_Tying,Needle_Passing")
    ap.add_argument("--runs", default="", help="comma-separated run directories (best.pt)")
    ap.add_argument("--traces", type=int, default=5)
    ap.add_argument("--conditions", default=",".join(CONDS))
    ap.add_argument("--figure", type=Path, default=Path("docs/figures/combined_weights_b2.png"))
    ap.add_argument("--out", type=Path, default=Path("runs/combined"))
    ap.add_argument("--merge", default="", help="comma-separated combined.json files: only print them")
    ap.add_argument("--latency-only", action="store_true",
                    help="only the step latency (candidates fitted on 3 training trials: same cost per tick)")
    a = ap.parse_args()
    if a.latency_only:
        torch.set_num_threads(1)
        split = split_by_user(load_or_synthesize(a.data, "Knot_Tying"))
        ce = combined_from_checkpoint(a.runs.split(",")[0]).fit(fit_streams(split.train[:3]),
                                                               weight_streams=fit_streams(split.val[:1]))
        for c in ("c3", "b2"):
            print(c, latency(ce, make_streams(split.test[:1], c, [0])[0], ticks=3000))
        return
    if a.merge:
        merge([Path(f) for f in a.merge.split(",")])
        return
    torch.set_num_threads(1)
    conds = [c for c in a.conditions.split(",") if c]
    run_dirs = [Path(r) for r in a.runs.split(",") if (Path(r) / "best.pt").is_file()]
    print("runs:", ", ".join(map(str, run_dirs)))
    report: dict = {"runs": [str(r) for r in run_dirs], "traces": a.traces, "tasks": {}}
    for task in [t for t in a.tasks.split(",") if t]:
        split = split_by_user(load_or_synthesize(a.data, task))
        train, val = fit_streams(split.train), fit_streams(split.val)
        per_run = []
        for r in run_dirs:
            t0 = time.perf_counter()
            ce = combined_from_checkpoint(str(r)).fit(train, weight_streams=val)
            print(f"{task} {r.name}: fitted in {time.perf_counter() - t0:.0f} s, eta {ce.eta_}, "
                  f"discount {ce.discount_}", flush=True)
            per_run.append({"run": str(r), "eta": ce.eta_.tolist(), "discount": ce.discount_.tolist(),
                            "rmse": score(ce, split.test, conds, a.traces)})
            partial = {**report, "tasks": {**report["tasks"], task: {"per_run": per_run}}}
            write_json(partial, a.out / "combined.json")
        report["tasks"][task] = {"per_run": per_run}
        print_tables(task, per_run)
        if task == "Knot_Tying":
            report["latency"] = latency(ce, make_streams(split.test[:1], "c3", [0])[0])
            print("step latency:", report["latency"])
            print("figure:", weights_figure(ce, split.test, a.figure))
        write_json(report, a.out / "combined.json")


if __name__ == "__main__":
    main()
