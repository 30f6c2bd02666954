"""Peers side by side (issue 31): neuralforecast's models and a filterpy Kalman filter on the protocol.

    python experiments/peers/run.py --data ../shared/data/jigsaws --peers peer-kalman-cv,peer-nhits
    python experiments/peers/run.py --tiny      # seconds, synthetic data (the test suite)

Each peer is fitted once on the training users (B, D, F, G, H; ``fit_estimator``: validation user C's
streams where the peer takes them), scored by ``tipcast.benchmark.evaluate.iter_cells`` on every condition
(test users E, I, trace seeds 0..K-1: the protocol's traces, the same as every committed tipcast number)
and, with ``--coverage``, wrapped by tipcast's conformal bound calibrated on user C (``calibrate_bound``).
Rows are appended to OUT/rows.jsonl as each cell finishes (a run that is cut off keeps what it did), with
the code version; ``--table`` renders OUT/rows.jsonl beside tipcast's committed default (``combined``).
Needs the extra: ``pip install 'tipcast[peers]'``.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import subprocess
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from tipcast.benchmark.evaluate import Safety, fit_estimator, iter_cells  # noqa: E402
from tipcast.cli.options import load_split  # noqa: E402
from tipcast.estimators import make_estimator  # noqa: E402
from tipcast.kinematics import split_by_user, synthetic_task  # noqa: E402
from tipcast.kinematics.synthetic import SyntheticConfig  # noqa: E402
from tipcast.protocol.streams import fit_streams, make_streams  # noqa: E402
from tipcast.safety.calibration import CAL_SEEDS, calibrate_bound  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
FULL = REPO / "docs" / "results" / "full" / "tables"
CONDITIONS = ("c1", "c2", "c3", "c4", "c5", "c6", "b1", "b2", "b3")
#: tipcast's shipped default (the live path: the network inside the online combination with damped velocity)
DEFAULT = "combined"


def commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def tick_time_us(est, stream) -> dict:
    """Per-tick cost of ``step`` on one stream, one thread: mean over all ticks, and the worst lost tick
    (the one that runs the forward pass)."""
    torch.set_num_threads(1)
    est.reset()
    frames, rec = stream.trial.frames, stream.received
    times = np.empty(len(stream))
    for t in range(len(stream)):
        t0 = time.perf_counter()
        est.step(frames[t] if rec[t] else None)
        times[t] = time.perf_counter() - t0
    lost = ~np.asarray(rec, bool)
    return {"tick_mean_us": 1e6 * float(times.mean()), "tick_lost_p99_us": 1e6 * float(np.percentile(
        times[lost], 99)) if lost.any() else None}


def peer(name: str, tiny: bool, max_steps: int, suffix: str = "", scaler: str = "standard"):
    """A peer by name (a tipcast registry name too, e.g. damped-velocity as a check of the traces);
    ``suffix`` tells a variant's rows apart (e.g. a longer budget)."""
    from tipcast.peers import make_peer

    if not name.startswith("peer-"):
        return make_estimator(name)
    if name.startswith("peer-kalman"):  # tiny: a fixed (q, r), the grid costs half a minute of filterpy
        return make_peer(name, q=1e-9, r=1e-12) if tiny else make_peer(name)
    return make_peer(name, max_steps=3 if tiny else max_steps, name=name + suffix, scaler_type=scaler)


#: validation user C's conditions (trace seed 0) that choose a forecasting peer's gap fill
FILL_CONDITIONS = ("c1", "c4", "b1")


def choose_fill(est, split, tiny: bool, conds: tuple[str, ...] = FILL_CONDITIONS) -> dict:
    """Set ``est.fill`` to the fill with the lowest lost-step RMSE on validation user C (pooled over
    ``FILL_CONDITIONS``, one trace): the one choice made after training, never on a test user. The fill is
    how the window is read at inference, not what ``fit`` learnt, so it is set without refitting."""
    from tipcast.peers.forecast import FILLS

    conds = conds[:1] if tiny else conds
    scores = {}
    for fill in FILLS:
        est.fill = fill
        cells = list(iter_cells(est, split, conds, 1, fit=False, eval_set="val", progress=False))
        sq = sum(c.metrics["rmse_lost_mm"] ** 2 * c.metrics["lost_steps"] for c in cells)
        scores[fill] = float(np.sqrt(sq / sum(c.metrics["lost_steps"] for c in cells)))
        print(f"  {est.name} fill {fill}: validation user C lost-step RMSE {scores[fill]:.3f} mm", flush=True)
    est.fill = min(scores, key=scores.get)
    return {"fill": est.fill, "fill_val_rmse_mm": scores, "fill_conditions": list(conds)}


def run(args: argparse.Namespace) -> list[dict]:
    if args.tiny:  # 3 users' worth of short synthetic trials: the whole run in seconds
        split = split_by_user(synthetic_task(0, trials_per_user=1,
                                             config=SyntheticConfig(min_frames=300, max_frames=400)))
    else:
        split = load_split(args.data, args.task)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows_path = out / "rows.jsonl"
    code = commit()
    rows = []
    for name in args.peers:
        est = peer(name, args.tiny, args.max_steps, args.suffix, args.scaler)
        t0 = time.perf_counter()
        fit_estimator(est, fit_streams(split.train), split)
        fit_s = time.perf_counter() - t0
        chosen = choose_fill(est, split, args.tiny, args.fill_conditions) if hasattr(est, "fill") else {}
        safety = None
        if name in args.coverage:
            seeds = CAL_SEEDS[:1] if args.tiny else CAL_SEEDS[:args.cal_seeds]
            feedback = "own" if name in args.own else "reference"
            t0 = time.perf_counter()
            # feedback "reference" exists only where calibrate_bound still takes the option (later code keeps
            # "own" alone): then every peer gets "own"
            if "feedback" in inspect.signature(calibrate_bound).parameters:
                bound = calibrate_bound(est, split, 0.05, seeds=seeds, feedback=feedback)
            else:
                bound, feedback = calibrate_bound(est, split, 0.05, seeds=seeds), "own"
            safety = Safety(alpha=0.05, preset={id(est): bound})
            cal_s, cal = time.perf_counter() - t0, {"feedback": feedback, "cal_seeds": list(seeds)}
        timing = tick_time_us(est, make_streams(split.test[:1], "c3", [0])[0])
        for cell in iter_cells(est, split, args.conditions, args.traces, fit=False, progress=False,
                               safety=safety):
            m = cell.metrics
            row = {"estimator": m["estimator"], "condition": m["condition"], "task": args.task,
                   "rmse_lost_mm": m["rmse_lost_mm"], "rmse_all_mm": m["rmse_all_mm"],
                   "lost_steps": m["lost_steps"], "coverage_lost": m.get("coverage_lost"),
                   "radius_mean_mm": m.get("radius_mean_mm"), "traces": m["traces"],
                   "test_trials": len(m["trials"]), "fit_s": fit_s, **timing, **chosen,
                   "bound": cal if safety else None, "cal_s": cal_s if safety else None,
                   "params": m["params"] if "gate" not in m["params"] else
                   {k: v for k, v in m["params"].items() if k != "gate"},
                   "code": code, "data": "synthetic" if args.tiny else str(args.data)}
            rows.append(row)
            with rows_path.open("a") as f:
                f.write(json.dumps(row, default=float) + "\n")
            cov = "" if row["coverage_lost"] is None else f" coverage {100 * row['coverage_lost']:.1f} %"
            print(f"{row['estimator']} {row['condition']}: RMSE lost {row['rmse_lost_mm']:.3f} mm{cov}",
                  flush=True)
    return rows


def committed_default() -> tuple[dict, dict]:
    """tipcast's committed numbers on the same traces (docs/results/full: Knot_Tying, E and I, seeds 0..4):
    {estimator: {condition: rmse}} and {condition: coverage} of the default's bound."""
    rmse = {r["estimator"].split(" ")[0]: r for r in
            json.loads((FULL / "rmse_lost_by_condition.json").read_text())["rows"]}
    cov = {r["condition"]: r["coverage_lost_pct"] / 100 for r in
           json.loads((FULL / "safety_coverage.json").read_text())["rows"]
           if r["estimator"].split(" ")[0] == DEFAULT}
    return rmse, cov


def table(rows: list[dict], committed: bool = True) -> str:
    """Markdown: per condition tipcast's default, the best peer, their ratio, and every peer's RMSE
    (``committed``: with tipcast's committed JIGSAWS numbers; not beside synthetic ones)."""
    rmse, cov = committed_default() if committed else ({}, {})
    # a run with fewer traces than the protocol's 5 is a row of its own, labelled (K=n): other traces
    rows = [{**r, "estimator": r["estimator"] + ("" if r["traces"] == 5 or not committed else
                                                  f" (K={r['traces']})")} for r in rows]
    conds = [c for c in CONDITIONS if any(r["condition"] == c for r in rows)]
    names = list(dict.fromkeys(r["estimator"] for r in rows))
    cell = {(r["estimator"], r["condition"]): r for r in rows}
    head = ["estimator", *conds]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    def line(label, vals):
        lines.append("| " + " | ".join([label, *vals]) + " |")
    if DEFAULT in rmse:
        line(f"tipcast default ({DEFAULT}, committed)", [f"{rmse[DEFAULT][c]:.3f}" for c in conds])
    for n in names:
        line(n, [f"{cell[(n, c)]['rmse_lost_mm']:.3f}" if (n, c) in cell else "" for c in conds])
    peers = [n for n in names if n.startswith("peer-") and "(K=" not in n]
    best = {c: min((cell[(n, c)] for n in peers if (n, c) in cell), key=lambda r: r["rmse_lost_mm"],
                   default=None) for c in conds}
    if DEFAULT in rmse and peers:
        line("best peer", [best[c]["estimator"] if best[c] else "" for c in conds])
        line("**default / best peer**", [f"{rmse[DEFAULT][c] / best[c]['rmse_lost_mm']:.2f}" if best[c]
                                         else "" for c in conds])
    for n in names:  # a K < 5 peer is paired with damped velocity on its own traces
        ref = "damped-velocity" + n[n.index(" (K="):] if "(K=" in n and n.startswith("peer-") else None
        if ref in names:
            line(f"{n} / {ref}", [f"{cell[(n, c)]['rmse_lost_mm'] / cell[(ref, c)]['rmse_lost_mm']:.2f}"
                                  if (n, c) in cell and (ref, c) in cell else "" for c in conds])
    if DEFAULT in rmse and "damped-velocity" in rmse:
        line(f"{DEFAULT} / damped-velocity (committed, K=5)",
             [f"{rmse[DEFAULT][c] / rmse['damped-velocity'][c]:.2f}" for c in conds])
    covs = [n for n in names if any(cell.get((n, c), {}).get("coverage_lost") is not None for c in conds)]
    if covs:
        lines += ["", "95 % bound, coverage of the lost steps (%):", "",
                  "| estimator | " + " | ".join(conds) + " |", "|" + "---|" * (len(conds) + 1)]
        if cov:
            line(f"tipcast default ({DEFAULT}, committed)", [f"{100 * cov[c]:.1f}" for c in conds])
        for n in covs:
            vals = [cell.get((n, c), {}).get("coverage_lost") for c in conds]
            line(n, ["" if v is None else f"{100 * v:.1f}" for v in vals])
    return "\n".join(lines)


def timing_table(rows: list[dict]) -> str:
    """Per estimator: fit wall time, per-tick step cost on one thread, the gap fill chosen on user C."""
    first = {}
    for r in rows:
        first.setdefault((r["estimator"], r["traces"]), r)
    lines = ["| estimator | traces | fit (s, wall, shared CPU) | step mean (µs) | lost tick p99 (µs) "
             "| fill (user C) |", "|---|---|---|---|---|---|"]
    for (name, k), r in first.items():
        p99 = "" if r.get("tick_lost_p99_us") is None else f"{r['tick_lost_p99_us']:.0f}"
        lines.append(f"| {name} | {k} | {r['fit_s']:.0f} | {r['tick_mean_us']:.0f} | {p99} | "
                     f"{r.get('fill', '')} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="../shared/data/jigsaws")
    p.add_argument("--task", default="Knot_Tying")
    p.add_argument("--peers", default="peer-kalman-cv,peer-kalman-ca,peer-nhits,peer-patchtst,peer-informer")
    p.add_argument("--conditions", default=",".join(CONDITIONS))
    p.add_argument("--traces", type=int, default=5)
    p.add_argument("--max-steps", type=int, default=800, help="optimisation steps (tipcast's default: 800)")
    p.add_argument("--scaler", default="standard", help="neuralforecast scaler_type (identity: the default)")
    p.add_argument("--fill-conditions", default=",".join(FILL_CONDITIONS),
                   help="user C's conditions that choose the gap fill (Informer: b1 only, for its cost)")
    p.add_argument("--suffix", default="", help="appended to each neuralforecast peer's name (a variant)")
    p.add_argument("--coverage", default="", help="peers to wrap by the conformal bound (comma-separated)")
    p.add_argument("--own", default="peer-kalman-cv,peer-kalman-ca",
                   help="peers whose bound uses feedback 'own' (the default's); the others 'reference'")
    p.add_argument("--cal-seeds", type=int, default=1, help="calibration trace seeds on user C (of 5)")
    p.add_argument("--out", default=str(REPO / "docs" / "results" / "peers"))
    p.add_argument("--table", action="store_true", help="only render OUT/rows.jsonl")
    p.add_argument("--tiny", action="store_true", help="synthetic, 3 training steps, 1 trace, 2 conditions")
    args = p.parse_args(argv)
    for key in ("peers", "conditions", "coverage", "own", "fill_conditions"):
        setattr(args, key, [x for x in getattr(args, key).split(",") if x])
    if args.tiny:
        try:
            import filterpy  # noqa: F401
            import neuralforecast  # noqa: F401
        except ImportError:
            print("peers --tiny skipped: the extra is not installed (pip install 'tipcast[peers]')")
            return 0
        import tempfile

        args.out = tempfile.mkdtemp(prefix="peers-tiny-")
        args.peers, args.conditions, args.traces = ["peer-kalman-cv", "peer-nhits"], ["c3", "b1"], 1
        args.coverage = args.peers
    if not args.table:
        run(args)
    rows = [json.loads(x) for x in (Path(args.out) / "rows.jsonl").read_text().splitlines() if x.strip()]
    text = table(rows, committed=not args.tiny) + "\n\n" + timing_table(rows)
    print(text)
    if args.table:  # the committed rendering beside the rows
        codes = ", ".join(sorted({r["code"] for r in rows}))
        (Path(args.out) / "results.md").write_text(
            f"# Peers side by side (issue 31)\n\nRendered by `python experiments/peers/run.py --table` from "
            f"`rows.jsonl` (code {codes}); what was run and why: experiments/peers/README.md.\n\n"
            f"RMSE (mm) on the lost steps, Knot_Tying test users E, I:\n\n{text}\n")
    return 0


if __name__ == "__main__":
    main()  # no sys.exit: tests/experiments runs this file in its own process with runpy
