"""Another robot's recording, the way a new user meets it: does tipcast, driven only by the README's commands,
keep its 95 % bound at 93-97 % on every condition and `combined` at most 1.00x the best classical estimator?

The issue's hidden check imports a public recording of another teleoperated surgical robot: one whitespace-
separated text file per arm, positions in microns, about 250 Hz with uneven sample times, and pauses whenever
the operator lifts the pedal. That recording is kept outside the project, so this experiment writes a stand-in
with the same shape from real surgical motion: JIGSAWS Knot_Tying's PSM tips (users B..I), moved onto a
jittered ~250 Hz clock per arm by a cubic spline, with encoder-level noise, in microns, and 2-4 pauses per
trial during which the arm stands still and nothing is logged (the PSM is disengaged while the pedal is up).
Nothing of tipcast's own code writes the files (numpy and scipy only), so the readers meet them as a user's.

Then, as a user would: ``tipcast inspect``, ``tipcast import --files '{user}_{rep}_{arm}' --time 2
--position 3,4,5 --unit um``, ``tipcast evaluate --intervals 0.95 --governor``, at the recording's own rate
and resampled to 30 Hz (``--rate 30`` at import).

Usage: ``python experiments/other_robot/run.py [--data ../shared/data/jigsaws] [--traces 3]
[--rates native,30] [--out DIR] [--tiny]``.
``--tiny`` uses the built-in synthetic trials (no data) and one trace.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

HERE = Path(__file__).resolve().parent
RATE_HZ = 250.0
CLASSICAL = ("hold-last", "linear", "velocity", "damped-velocity", "kalman-cv", "kalman-ca")


def tips(data: Path | None) -> list[tuple[str, str, np.ndarray]]:
    """(user, rep, (T, 6) PSM tips in m at 30 Hz) per trial: JIGSAWS Knot_Tying's, or (no ``data``) one short
    synthetic trial per user."""
    from tipcast.kinematics import load_or_synthesize  # only to read the source motion, never to write

    trials = load_or_synthesize(data, "Knot_Tying")
    if data is None:
        return [(t.user, t.name[-3:], t.psm_position[:450]) for t in trials if t.name.endswith("001")]
    return [(t.user, t.name[-3:], t.psm_position) for t in trials]


def write_arm_files(out: Path, seed: int = 0, data: Path | None = None, noise_m: float = 5e-6) -> int:
    """One file per arm and trial, ``{user}_{rep}_{arm}.txt``: columns sample index, time (s), x, y, z (µm),
    whitespace-separated, no header. Returns the number of trials written."""
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    n = 0
    for user, rep, pos in tips(data):
        T = len(pos)
        motion_end = (T - 1) / 30.0
        spline = CubicSpline(np.arange(T) / 30.0, pos, axis=0)
        starts = np.sort(rng.uniform(0.1, 0.9, rng.integers(2, 5))) * motion_end
        lengths = rng.uniform(0.3, 3.0, len(starts))
        for a, arm in enumerate(("PSM2", "PSM1")):  # left, right by dVRK's names
            # the arm's own clock: 4 ms ± 15 %, a few late samples (a busy logger)
            dt = np.clip(rng.normal(1 / RATE_HZ, 0.15 / RATE_HZ, int(motion_end * RATE_HZ * 1.2)), 2e-4, None)
            late = rng.random(len(dt)) < 0.002
            dt[late] += rng.uniform(0.01, 0.03, late.sum())
            tm = np.cumsum(dt) - dt[0] * rng.random()
            tm = tm[(tm >= 0) & (tm <= motion_end)]
            # the pedal up: the motion stops (the log clock goes on, logging nothing)
            shift = np.zeros_like(tm)
            for s, L in zip(starts, lengths, strict=True):
                shift[tm > s] += L
            xyz = spline(tm)[:, 3 * a:3 * a + 3] + rng.normal(0, noise_m, (len(tm), 3))
            rows = np.column_stack([np.arange(len(tm)), 1000.0 + tm + shift, xyz * 1e6])
            np.savetxt(out / f"{user}_{rep}_{arm}.txt", rows, fmt=["%d", "%.6f", "%.2f", "%.2f", "%.2f"])
        n += 1
    return n


def tipcast(*args: str) -> str:
    cmd = [sys.executable, "-m", "tipcast", *args]
    print("$", "tipcast", " ".join(args), flush=True)
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"tipcast {' '.join(args)} failed ({res.returncode}): {res.stderr.strip()[-2000:]}")
    return res.stdout


def summarise(results: dict) -> dict:
    """Per condition: damped velocity's coverage of the lost steps, and combined / best classical RMSE."""
    rows = results["results"]
    by = {}
    for r in rows:
        by.setdefault(r["condition"], {})[r["estimator"]] = r
    out = {}
    for cond, ests in by.items():
        best_name = min((e for e in CLASSICAL if e in ests), key=lambda e: ests[e]["rmse_lost_mm"])
        cov = {e: ests[e].get("coverage_lost") for e in ests}
        out[cond] = {"best_classical": best_name, "best_rmse_mm": ests[best_name]["rmse_lost_mm"],
                     "combined_ratio": (ests["combined"]["rmse_lost_mm"] / ests[best_name]["rmse_lost_mm"]
                                        if "combined" in ests else None),
                     "coverage_lost": cov, "violations": {e: ests[e].get("limit_violations") for e in ests}}
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=HERE.parents[1] / "../shared/data/jigsaws")
    ap.add_argument("--traces", type=int, default=3)
    ap.add_argument("--rates", default="native,30")
    ap.add_argument("--conditions", default="c1,c2,c3,c4,c5,c6,b1,b2")
    ap.add_argument("--out", type=Path, default=None, help="write results.json here")
    ap.add_argument("--tiny", action="store_true")
    a = ap.parse_args(argv)
    data = None if a.tiny else a.data.resolve()
    traces, conditions = (1, "c3") if a.tiny else (a.traces, a.conditions)
    rates = "native" if a.tiny else a.rates
    report = {"command": "python experiments/other_robot/run.py " + " ".join(argv or sys.argv[1:]),
              "rates": {}}
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "raw"
        report["trials"] = write_arm_files(raw, data=data)
        print(tipcast("inspect", str(raw), "--files", "{user}_{rep}_{arm}", "--time", "2",
                      "--position", "3,4,5", "--unit", "um")[-3000:])
        for rate in rates.split(","):
            ds = Path(tmp) / f"ds_{rate}"
            extra = [] if rate == "native" else ["--rate", rate]
            tipcast("import", str(raw), "--files", "{user}_{rep}_{arm}", "--time", "2", "--position", "3,4,5",
                    "--unit", "um", *extra, "--out", str(ds))
            manifest = json.loads((ds / "manifest.json").read_text())
            t0 = time.perf_counter()
            tipcast("evaluate", "--data", str(ds), "--intervals", "0.95", "--governor",
                    "--traces", str(traces), "--conditions", conditions,
                    "--estimators", ",".join((*CLASSICAL, "combined")),
                    "--json", str(ds / "results.json"))
            summary = summarise(json.loads((ds / "results.json").read_text()))
            report["rates"][rate] = {"rate_hz": manifest.get("rate_hz"), "seconds": time.perf_counter() - t0,
                                     "conditions": summary}
            for cond, s in summary.items():
                cov = s["coverage_lost"].get("damped-velocity")
                print(f"{rate:>6} {cond:>4}  damped-velocity coverage {cov}"
                      f"  combined/best {s['combined_ratio']}  (best {s['best_classical']}"
                      f" {s['best_rmse_mm']:.3f} mm)")
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "results.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
