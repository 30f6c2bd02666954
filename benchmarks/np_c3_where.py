"""Where Needle_Passing c3's error is, and whether a task-fitted linear map would move it (issue 12).

1. From committed ``tipcast evaluate`` files (a Knot_Tying checkpoint scored on Needle_Passing), per k-bin of
   c3: the share of the network's lost-step squared error, its ratio to damped velocity, and ``combined``
   over the network.
2. A least-squares map of the last 4 ticks' PSM and master differences and velocities to p_{s+k} − p_s
   (``ridge_ceiling.design``; all ticks as anchors, no loss), fitted on Knot_Tying's or on Needle_Passing's
   training users, scored on Needle_Passing's validation user C, as a ratio to velocity extrapolation with a
   least-squares gain; and the Knot_Tying map with one least-squares gain per output refitted on
   Needle_Passing's training users. No test user is touched by part 2. Usage:

    PYTHONPATH=src:benchmarks .venv/bin/python benchmarks/np_c3_where.py --data ../shared/data/jigsaws \
        docs/results/combined/np_eval_all_kt_s1.json docs/results/combined/np_eval_classical.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from ridge_ceiling import design

from tipcast.benchmark.tables import markdown
from tipcast.kinematics import load_task, split_by_user


def bins_table(files: list[str], condition: str) -> str:
    rows = {}
    for f in files:
        results = json.loads(Path(f).read_text())["results"]
        rows.update({(r["estimator"], r["condition"]): r for r in results})
    net, dv, comb = (rows[e, condition]["rmse_by_gap"] for e in ("informer", "damped-velocity", "combined"))
    total = sum(v["steps"] * v["rmse_mm"] ** 2 for v in net.values() if v["steps"])
    out = [[k, str(v["steps"]), f"{v['steps'] * v['rmse_mm'] ** 2 / total:.3f}",
            f"{v['rmse_mm'] / dv[k]['rmse_mm']:.3f}", f"{comb[k]['rmse_mm'] / v['rmse_mm']:.4f}"]
           for k, v in net.items() if v["steps"]]
    return markdown(["k-bin", "lost steps", "share of the network's MSE", "network / damped velocity",
                     "combined / network"], out)


def ridge_table(data: str) -> str:
    kt = split_by_user(load_task(data, "Knot_Tying"))
    npt = split_by_user(load_task(data, "Needle_Passing"))

    def rmse(e: np.ndarray) -> float:
        return float(np.sqrt(np.mean(e**2)))

    out = []
    for k in (1, 2, 4, 8):
        (Xk, Yk, Vk), (Xn, Yn, _) = design(kt.train, 4, k, True), design(npt.train, 4, k, True)
        w_kt, w_np = np.linalg.lstsq(Xk, Yk, rcond=None)[0], np.linalg.lstsq(Xn, Yn, rcond=None)[0]
        g = float((Vk * Yk).sum() / (Vk * Vk).sum())
        pred = Xn @ w_kt
        a = (pred * Yn).sum(0) / (pred * pred).sum(0)  # one gain per output, on NP's training users
        Xe, Ye, Ve = design(npt.val, 4, k, True)
        base = rmse(Ye - g * Ve)
        out.append([str(k), f"{rmse(Ye - Xe @ w_kt) / base:.3f}", f"{rmse(Ye - Xe @ w_np) / base:.3f}",
                    f"{rmse(Ye - (Xe @ w_kt) * a) / base:.3f}", " ".join(f"{x:.2f}" for x in a)])
    return markdown(["k", "KT-fitted map", "NP-fitted map", "KT map, NP gains", "NP gains"], out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", help="evaluate JSONs holding informer, combined, damped-velocity")
    ap.add_argument("--data", required=True)
    ap.add_argument("--condition", default="c3")
    args = ap.parse_args()
    print(f"Needle_Passing {args.condition}, by k-bin ({args.files[0]}):\n")
    print(bins_table(args.files, args.condition))
    print("\nLinear maps on Needle_Passing's user C (ratio to velocity with a least-squares gain):\n")
    print(ridge_table(args.data))


if __name__ == "__main__":
    main()
