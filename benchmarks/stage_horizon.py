"""Would a longer horizon and far taps help the linear stage on long bursts? (validation user C only)

The ridge stage of ``tipcast.training.linear_stage`` (one fit per horizon step, λ per step chosen on user C)
with horizon H = 128 on windows of L ticks, seeing the last 16 ticks plus ticks at ``--far`` lags. Printed:
the ratio to the damped-velocity prior per condition on the lost steps within 128 of their anchor, for the
forecast used as is ("H=128") and cut at step 32 with the step-32 correction held beyond it, as the default
estimator does ("H=32+hold"). Usage:

    python benchmarks/stage_horizon.py --data ../shared/data/jigsaws --seq-len 48
    python benchmarks/stage_horizon.py --data ../shared/data/jigsaws --seq-len 128 --far 24,32,48,64,96,127
"""

from __future__ import annotations

import argparse

import numpy as np

from tipcast.kinematics import load_task, split_by_user
from tipcast.neural.features import FeatureConfig
from tipcast.neural.windows import build_source
from tipcast.training.config import ALL_CONDITIONS
from tipcast.training.data import epoch_seed, prepare, send
from tipcast.training.linear_stage import design_matrix, fit_linear_stage
from tipcast.training.trainer import forecast_metrics

H = 128


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--task", default="Knot_Tying")
    ap.add_argument("--seq-len", type=int, default=48)
    ap.add_argument("--far", default="", help="extra lags (ticks before the anchor), comma separated")
    a = ap.parse_args()
    L, far = a.seq_len, [int(x) for x in a.far.split(",") if x]
    cfg = FeatureConfig(seq_len=L, label_len=16, horizon=H)
    split = split_by_user(load_task(a.data, a.task))
    prior, stats = prepare(split.train, ALL_CONDITIONS, cfg, 0)
    taps = list(range(L - 16, L)) + [L - 1 - j for j in far]

    sources = [build_source(send(split.train, ALL_CONDITIONS, [epoch_seed(0, -2 - i)]), prior, stats, cfg,
                            groups=ALL_CONDITIONS) for i in range(3)]
    vs = build_source(send(split.val, ALL_CONDITIONS, range(1)), prior, stats, cfg, groups=ALL_CONDITIONS)
    W, bias, _ = fit_linear_stage(sources, vs, prior, stats, taps, chunk=2048)
    b = vs.batch(np.arange(len(vs)), prior, stats)
    X = design_matrix(b, taps)[:, :-1]
    scale = np.asarray(stats.target_scale)
    delta = np.einsum("nf,kfo->nko", X, W) + bias
    full = b["prior"] + scale * delta
    held = full.copy()
    held[:, 32:] = b["prior"][:, 32:] + scale[31] * delta[:, 31:32]
    print(f"| L={L}, far taps {far or 'none'} | mean | " + " | ".join(ALL_CONDITIONS) + " |")
    print("|---|---|" + "---|" * len(ALL_CONDITIONS))
    for name, fc in (("H=128", full), ("H=32+hold", held)):
        m = forecast_metrics(fc, b, ALL_CONDITIONS)
        print(f"| {name} | {m['score']:.4f} | " + " | ".join(f"{m['ratio'][c]:.3f}" for c in ALL_CONDITIONS)
              + " |")


if __name__ == "__main__":
    main()
