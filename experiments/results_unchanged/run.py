"""Are the committed results unchanged by the refactor? Recompute a sample of cells, compare bit for bit.

    PYTHONPATH=src OMP_NUM_THREADS=1 python experiments/results_unchanged/run.py \
        [--data /work/shared/data/jigsaws] [--reports full cross-task] [--quick] [--out values.json]

For each report (``docs/results/<report>``: its ``benchmark.json`` is the config the cells were made with)
this rebuilds the sampled cells exactly as the grid does (``grid.build_estimator`` + ``grid.run_cell`` under
one BLAS thread, as ``schedule.cell_task`` runs them), with the bound loaded from the report's committed
calibration file (``calibrations/<model>.json``: old files must still load) and, for the damped-velocity
model, calibrated afresh as well (``grid.calibrate_cell_bound``) and compared to that file. The recomputed
cells go through the report's own table functions (``report_tables`` / ``report_safety``), and every number
is compared with ``==`` to the committed ``tables/*.json``: bit-identical or not, no tolerance.

Sample (``--quick`` keeps the first line of each):
- full (Knot_Tying): hold-last, linear, velocity and damped velocity on c1, c5 and the burst b2 (the figure
  condition, whose cell also sweeps the governor's r_max), the two Kalman filters on b2 (their cells cost
  ~5 min each on the shared 2-core machine: the bound's own-feedback tables are a per-tick loop): lost-step
  RMSE (``rmse_lost_by_condition``) and the bound's coverage (``safety_every_estimator``); damped
  velocity's coverage / radius / oracle / ratio (``safety_coverage``) and governor columns
  (``safety_governor``).
- cross-task (train Knot_Tying, test Needle_Passing): damped velocity and velocity on c3 and b1, the same
  columns.
Neural cells: the reports' checkpoints were not committed (``docs/results`` holds none), so no neural cell
of the reports can be recomputed. The committed neural numbers that can be are the estimates of the two
checkpoints in ``tests/data/checkpoints`` (an Informer and a GRU with a projection, ``expected.npz``, made by
``tests/data/make_checkpoints.py`` at commit a3a1db1). Those were not bit-identical before this refactor
either (main at 4121862 differs from them in 20 / 12 of 1500 entries, by < 1e-11 m: older code), so they are
compared to 1e-9 m as the test suite does, batched and tick by tick; the recomputed estimates are written to
``--out`` so that two trees can be compared bit for bit (``--neural-only`` / ``--tiny`` runs just this part).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from threadpoolctl import threadpool_limits

from tipcast.benchmark import report_safety as rs
from tipcast.benchmark.grid import (
    BASE,
    BenchmarkConfig,
    CellKey,
    build_estimator,
    calibrate_cell_bound,
    load_folds,
    run_cell,
)
from tipcast.benchmark.profiles import Ablation, Profile
from tipcast.benchmark.report_tables import table_per_condition
from tipcast.benchmark.results import Results
from tipcast.safety.calibration import load_calibration

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = {
    "full": [(["hold-last", "linear", "velocity", "damped-velocity"], ["c1", "c5", "b2"]),
             (["kalman-cv", "kalman-ca"], ["b2"])],
    "cross-task": [(["damped-velocity", "velocity"], ["c3", "b1"])],
}
QUICK = {"full": [(["damped-velocity", "kalman-cv"], ["b2"])], "cross-task": [(["damped-velocity"], ["b1"])]}


def load_config(report: Path, data: str) -> BenchmarkConfig:
    c = json.loads((report / "benchmark.json").read_text())["config"]
    p = dict(c["profile"])
    p["ablations"] = tuple(Ablation(a["name"], a["label"], a["overrides"]) for a in p["ablations"])
    for k in ("classical", "neural", "conditions", "playout_delays"):
        p[k] = tuple(p[k])
    return BenchmarkConfig(profile=Profile(**p), data=data, task=c["task"], train_task=c["train_task"],
                           test_task=c["test_task"], louo=c["louo"])


def committed(report: Path, name: str) -> list[dict]:
    return json.loads((report / "tables" / f"{name}.json").read_text())["rows"]


def same(a: float, b: float) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def compare_calibration(bound, path: Path) -> list[tuple[str, float, float]]:
    doc = json.loads(path.read_text())["bound"]
    new = bound.to_dict()
    rows = [(f"quantiles[{i}]", q, n) for i, (q, n) in enumerate(zip(doc["quantiles"], new["quantiles"],
                                                                    strict=True))]
    rows += [(f"sigma_default[{i}]", q, n) for i, (q, n) in enumerate(zip(doc["sigma_default"],
                                                                          new["sigma_default"], strict=True))]
    return rows + [(k, doc[k], new[k]) for k in ("gain", "tau")]


def run_report(name: str, data: str, sample: list, values: dict) -> list[tuple[str, float, float]]:
    report = ROOT / "docs" / "results" / name
    cfg = load_config(report, data)
    split = load_folds(cfg)["protocol"]
    checks: list[tuple[str, float, float]] = []
    cells: dict[CellKey, dict] = {}
    for estimators, conditions in sample:
        for est_name in estimators:
            key0 = CellKey(est_name, BASE, None, conditions[0], "protocol")
            with threadpool_limits(limits=1):
                t0 = time.perf_counter()
                est, _ = build_estimator(Path("/nonexistent"), cfg, key0, split, False)
                cal_path = report / "calibrations" / f"{key0.model_id}.json"
                bound = load_calibration(cal_path)[0]
                if est_name == "damped-velocity":
                    fresh = calibrate_cell_bound(cfg, est, split)
                    checks += [(f"{name}/calibration/{est_name}/{k}", a, b)
                               for k, a, b in compare_calibration(fresh, cal_path)]
                for c in conditions:
                    key = CellKey(est_name, BASE, None, c, "protocol")
                    cell = run_cell(cfg, key, est, split, bound)
                    cell.pop("figure", None)
                    cells[key] = cell
                print(f"  {name}: {est_name} x {conditions} in {time.perf_counter() - t0:.0f} s", flush=True)
    res = Results(cfg, cells, list(cells))
    values[name] = {k.id: {"metrics": c["metrics"], "safety": c.get("safety")} for k, c in cells.items()}
    rmse = {r["estimator"]: r for r in table_per_condition(res).raw}
    rmse_old = {r["estimator"]: r for r in committed(report, "rmse_lost_by_condition")}
    every_old = {r["estimator"]: r for r in committed(report, "safety_every_estimator")}
    cov_old = {(r["estimator"], r["condition"]): r for r in committed(report, "safety_coverage")}
    gov_old = {(r["estimator"], r["condition"]): r for r in committed(report, "safety_governor")}
    for key in cells:
        e, c = key.estimator, key.condition
        row = next(r for r in res.rows if r.estimator == e)
        checks.append((f"{name}/{e}/{c}/rmse_lost_mm", rmse_old[e][c], rmse[e][c]))
        cov = rs._per_seed(res, row, [c], rs._mean("coverage_lost", 100.0))[0]
        checks.append((f"{name}/{e}/{c}/coverage_pct", every_old[e][f"coverage_{c}_pct"], cov))
        if (e, c) in cov_old:
            old = cov_old[(e, c)]
            new = {"radius_mean_mm": rs._per_seed(res, row, [c], rs._mean("radius_mean_mm"))[0],
                   "oracle_radius_mm": rs._per_seed(res, row, [c], rs._mean("oracle_radius_mm"))[0],
                   "radius_over_oracle": rs._per_seed(res, row, [c], rs._ratio)[0]}
            checks += [(f"{name}/{e}/{c}/{k}", old[k], v) for k, v in new.items()]
        if (e, c) in gov_old:
            old = gov_old[(e, c)]
            for col, _, scale, _ in rs.GOVERNOR_COLUMNS:
                new = rs._per_seed(res, row, [c], rs._mean(col, scale))[0]
                checks.append((f"{name}/{e}/{c}/{col}", old[col], new))
    return checks


def neural_checks(values: dict) -> list[tuple[str, float, float]]:
    """The committed estimates of the test checkpoints (see the module docstring), entry by entry."""
    import numpy as np
    import torch

    from tipcast.estimators.neural import NeuralEstimator
    from tipcast.kinematics import Trial, synthetic_task
    from tipcast.network import transmit

    torch.set_num_threads(1)
    data = ROOT / "tests" / "data" / "checkpoints"
    t = synthetic_task(seed=0, n_users=8, trials_per_user=1)[2]  # the stream make_checkpoints.py scored
    stream = transmit(Trial(name=t.name, task=t.task, user=t.user, frames=t.frames[:250].copy()), "b1",
                      seed=3)
    checks = []
    for name in ("informer", "gru_projection"):
        expected = np.load(data / "expected.npz")[name]
        est = NeuralEstimator.from_checkpoint(data / name)
        batch = est.estimate(stream)
        est.reset()
        stepped = np.stack([est.step(stream.observed_frame(k), stream.features[k])
                            for k in range(len(stream))])
        for path, out in (("estimate", batch), ("step", stepped)):
            worst = float(np.abs(out - expected).max())
            checks.append((f"neural/{name}/{path}: max |diff| <= 1e-9 m", True, worst <= 1e-9))
            values.setdefault("neural", {})[f"{name}/{path}"] = out.tolist()
            print(f"  neural {name} {path}: {int((out != expected).sum())} of {out.size} entries differ "
                  f"from expected.npz, max |diff| {worst:.2e} m", flush=True)
    return checks


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="/work/shared/data/jigsaws")
    ap.add_argument("--reports", nargs="+", default=["full", "cross-task"], choices=sorted(SAMPLE))
    ap.add_argument("--quick", action="store_true", help="one small sample per report")
    ap.add_argument("--out", help="write the recomputed cell metrics here (JSON), e.g. to diff two trees")
    ap.add_argument("--neural-only", "--tiny", action="store_true",
                    help="only the test checkpoints' estimates (seconds, no JIGSAWS data: the tiny run)")
    args = ap.parse_args(argv)
    values: dict = {}
    checks = neural_checks(values)
    for name in [] if args.neural_only else args.reports:
        checks += run_report(name, args.data, (QUICK if args.quick else SAMPLE)[name], values)
    bad = [c for c in checks if not same(c[1], c[2])]
    width = max(len(c[0]) for c in checks)
    for what, old, new in checks:
        print(f"{what:<{width}}  committed {old!r:<22} recomputed {new!r:<22} "
              f"{'identical' if same(old, new) else 'DIFFERENT'}")
    neural = sum(c[0].startswith("neural/") for c in checks)
    print(f"{len(checks) - len(bad)} of {len(checks)} checks pass: {len(checks) - neural} report numbers "
          f"compared bit for bit with the committed tables, {neural} neural ones to 1e-9 m"
          + ("" if not bad else f"; {len(bad)} FAIL"))
    if args.out:
        Path(args.out).write_text(json.dumps(values, indent=1, sort_keys=True))
    return 1 if bad else 0


if __name__ == "__main__":
    rc = main()
    if rc:  # only a failure exits (the suite runs --tiny in its own process)
        sys.exit(rc)
