"""What a longer window and horizon cost: the Informer's training step and per-tick forward, default config vs
a config file (e.g. benchmarks/configs/stage_long.json), timed interleaved in one process on one thread (so
the machine's load hits both alike). Random inputs of the right shapes; the cost does not depend on values.

    python benchmarks/horizon_cost.py --config benchmarks/configs/stage_long.json
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from tipcast.neural.models import build_model
from tipcast.runtime.export import example_inputs
from tipcast.training.config import TrainConfig


def _setup(cfg: TrainConfig, batch: int):
    torch.manual_seed(0)
    model = build_model(cfg.model, cfg.features, cfg.model_params)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    x = example_inputs(cfg.features, batch=batch)
    one = example_inputs(cfg.features, batch=1)
    target = torch.randn(batch, cfg.features.horizon, 6)
    return model, opt, x, one, target


def _train_step(model, opt, x, target) -> float:
    t0 = time.perf_counter()
    model.train()
    loss = ((model(*x) - target) ** 2).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
    return time.perf_counter() - t0


@torch.inference_mode()
def _forward(model, one) -> float:
    model.eval()
    t0 = time.perf_counter()
    model(*one)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--forwards", type=int, default=300)
    a = ap.parse_args()
    torch.set_num_threads(1)
    cfgs = {"default": TrainConfig(), "config": TrainConfig.load(a.config)}
    arms = {k: _setup(c, c.batch_size) for k, c in cfgs.items()}
    step = {k: [] for k in arms}
    fwd = {k: [] for k in arms}
    for i in range(a.steps + 3):
        for k, (m, o, x, _, y) in arms.items():
            t = _train_step(m, o, x, y)
            if i >= 3:  # warm-up
                step[k].append(t)
    for i in range(a.forwards + 10):
        for k, (m, _, _, one, _) in arms.items():
            t = _forward(m, one)
            if i >= 10:
                fwd[k].append(t)
    print("| config | L | H | training step (batch 64), median ms | forward (batch 1), p50 / p99 ms |")
    print("|---|---|---|---|---|")
    for k, c in cfgs.items():
        f = 1e3 * np.array(fwd[k])
        print(f"| {k} | {c.features.seq_len} | {c.features.horizon} | {1e3 * np.median(step[k]):.1f} | "
              f"{np.percentile(f, 50):.2f} / {np.percentile(f, 99):.2f} |")


if __name__ == "__main__":
    main()
