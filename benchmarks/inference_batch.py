"""Batched inference speed by batch size: each checkpoint's forward time per window on one thread, and whether
the forecasts are bit-identical to the 1024-window batches used before ``INFERENCE_BATCH`` (256); then the
end-to-end cost where it matters most: the lost tables after every received tick, which the bound's online
update checks (``lost_tables_and_scales``, horizon 60), at 1024 and at 256.

The windows are every received tick of validation user C's first streams (``anchors="all"``, as the bound's
own-shadow tables need them). Usage:

    PYTHONPATH=src .venv/bin/python benchmarks/inference_batch.py --data ../shared/data/jigsaws \
        runs/kt_s0 runs/quick/checkpoints/gru.base.s0.protocol
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from tipcast.benchmark.evaluate import fit_streams
from tipcast.benchmark.tables import markdown
from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import load_task, split_by_user
from tipcast.neural.forecast import forward, to_tensors
from tipcast.neural.windows import build_source

SIZES = (64, 128, 256, 512, 1024)


def per_window_ms(model: torch.nn.Module, batch: dict[str, torch.Tensor], size: int, repeats: int
                  ) -> tuple[float, torch.Tensor]:
    """Median over ``repeats`` of the time per window to forecast all of ``batch`` in chunks of ``size``."""
    n = len(batch["x_enc"])
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        chunks = ({k: v[i:i + size] for k, v in batch.items()} for i in range(0, n, size))
        out = torch.cat([forward(model, chunk) for chunk in chunks])
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times) / n, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--data", required=True)
    ap.add_argument("--task", default="Knot_Tying")
    ap.add_argument("--windows", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    streams = fit_streams(split_by_user(load_task(args.data, args.task)).val)[:3]
    rows, tables = [], []
    for ck in args.checkpoints:
        est = NeuralEstimator.from_checkpoint(ck)
        src = build_source(streams, est.prior, est.stats, est.feature_config, anchors="all")
        n = min(args.windows, len(src))
        batch = to_tensors(src.batch(np.arange(n), est.prior, est.stats))
        model = est.model.eval()
        with torch.inference_mode():
            _, ref = per_window_ms(model, batch, 1024, 1)
            cells = []
            for size in SIZES:
                ms, out = per_window_ms(model, batch, size, args.repeats)
                cells.append(f"{ms:.3f}" + ("" if torch.equal(out, ref) else " (differs)"))
        rows.append([ck, *cells])
        tables.append([ck, *lost_tables_seconds(est, streams[:2])])
    print(f"ms per window (median of {args.repeats}), one thread; '(differs)': not bit-identical to 1024\n")
    print(markdown(["checkpoint", *(f"batch {s}" for s in SIZES)], rows))
    print(f"\nlost tables after every received tick of {len(streams[:2])} streams (s, best of 2)\n")
    print(markdown(["checkpoint", "batch 1024", "batch 256", "identical"], tables))


def lost_tables_seconds(est: NeuralEstimator, streams: list) -> list[str]:
    """Seconds for the lost tables of ``streams`` at batch 1024 and 256, and whether they are equal."""
    est.fit(streams)
    out, secs = [], []
    for size in (1024, 256):
        est.batch_size = size
        best = float("inf")
        for _ in range(2):
            t = time.perf_counter()
            res = [est.lost_tables_and_scales(s, 60) for s in streams]
            best = min(best, time.perf_counter() - t)
        out.append(res)
        secs.append(f"{best:.2f}")
    same = all(np.array_equal(a[0], b[0], equal_nan=True) and (a[1] is b[1] is None or np.array_equal(
        a[1], b[1], equal_nan=True)) for a, b in zip(*out, strict=True))
    return [*secs, "yes" if same else "no"]


if __name__ == "__main__":
    main()
