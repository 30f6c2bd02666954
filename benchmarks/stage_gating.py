"""Does the linear stage want a different map when the history before the anchor has holes? (user C only)

Fits ``tipcast.training.linear_stage`` once on all training windows ("one stage", the default) and, gated,
twice: on the windows whose last 16 ticks were all received and on the rest, each applied to its own kind
of window. Printed: the fraction of clean-history windows per condition and the window-level ratio to the
damped-velocity prior per condition (validation user C, one fixed trace; 1.0 = prior). Usage:

    python benchmarks/stage_gating.py --data ../shared/data/jigsaws
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from tipcast.kinematics import load_task, split_by_user
from tipcast.neural.features import FeatureConfig
from tipcast.neural.windows import WindowSource, build_source
from tipcast.training.config import ALL_CONDITIONS
from tipcast.training.data import epoch_seed, prepare, send
from tipcast.training.linear_stage import design_matrix, fit_linear_stage
from tipcast.training.trainer import forecast_metrics

N = 16
_MASK_ROW = 12  # column of the received mask in WindowSource.rows (features.stream_rows)


def clean_history(src: WindowSource) -> np.ndarray:
    return src.rows[src.anchors[:, None] + np.arange(-N + 1, 1), _MASK_ROW].min(1) > 0.5


def subset(src: WindowSource, sel: np.ndarray) -> WindowSource:
    return replace(src, anchors=src.anchors[sel], stream_of=src.stream_of[sel], group_of=src.group_of[sel])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--task", default="Knot_Tying")
    a = ap.parse_args()
    cfg = FeatureConfig()
    split = split_by_user(load_task(a.data, a.task))
    prior, stats = prepare(split.train, ALL_CONDITIONS, cfg, 0)
    srcs = [build_source(send(split.train, ALL_CONDITIONS, [epoch_seed(0, -2 - i)]), prior, stats, cfg,
                         groups=ALL_CONDITIONS) for i in range(3)]
    vs = build_source(send(split.val, ALL_CONDITIONS, range(1)), prior, stats, cfg, groups=ALL_CONDITIONS)
    one = fit_linear_stage(srcs, vs, prior, stats, N)
    gated = {flag: fit_linear_stage([subset(s, clean_history(s) == flag) for s in srcs],
                                    subset(vs, clean_history(vs) == flag), prior, stats, N)
             for flag in (True, False)}
    b = vs.batch(np.arange(len(vs)), prior, stats)
    X = design_matrix(b, N)[:, :-1]
    cv = clean_history(vs)

    def apply(fit):
        return np.einsum("nf,kfo->nko", X, fit[0]) + fit[1]

    scale = np.asarray(stats.target_scale)
    print("| | mean | " + " | ".join(ALL_CONDITIONS) + " |\n|---|---|" + "---|" * len(ALL_CONDITIONS))
    print("| clean-history windows | " + f"{cv.mean():.2f} | "
          + " | ".join(f"{cv[vs.group_of == g].mean():.2f}" for g in range(len(ALL_CONDITIONS))) + " |")
    for name, d in (("one stage", apply(one)),
                    ("gated by clean history", np.where(cv[:, None, None], apply(gated[True]),
                                                        apply(gated[False])))):
        fc = b["prior"] + scale * d
        m = forecast_metrics(fc, b, ALL_CONDITIONS)
        print(f"| {name} | {m['score']:.4f} | " + " | ".join(f"{m['ratio'][c]:.3f}" for c in ALL_CONDITIONS)
              + " |")


if __name__ == "__main__":
    main()
