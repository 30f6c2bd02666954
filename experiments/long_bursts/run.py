"""What a longer window and horizon cost: the Informer's training step and per-tick forward, default config vs
config files (default: both committed configs of this experiment, ``configs/stage_gated.json`` and
``configs/stage_long.json``), timed interleaved in one process on one thread (so the machine's load hits all
alike). Random inputs of the right shapes; the cost does not depend on values.

    python -m experiments long_bursts [--config experiments/long_bursts/configs/stage_long.json]
    python -m experiments long_bursts --tiny     # one step and two forwards at batch 4 (the test suite)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from tipcast.neural.models import build_model
from tipcast.runtime.export import example_inputs
from tipcast.training.config import TrainConfig

CONFIGS = sorted((Path(__file__).resolve().parent / "configs").glob("*.json"))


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


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", action="append", type=Path, help="a TrainConfig file (repeatable)")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--forwards", type=int, default=300)
    ap.add_argument("--tiny", action="store_true", help="1 step and 2 forwards at batch 4")
    a = ap.parse_args(argv)
    if a.tiny:
        a.steps, a.forwards = 1, 2
    torch.set_num_threads(1)
    cfgs = {"default": TrainConfig()} | {p.stem: TrainConfig.load(p) for p in (a.config or CONFIGS)}
    arms = {k: _setup(c, 4 if a.tiny else c.batch_size) for k, c in cfgs.items()}
    step = {k: [] for k in arms}
    fwd = {k: [] for k in arms}
    warm_steps, warm_fwd = (0, 0) if a.tiny else (3, 10)
    for i in range(a.steps + warm_steps):
        for k, (m, o, x, _, y) in arms.items():
            t = _train_step(m, o, x, y)
            if i >= warm_steps:
                step[k].append(t)
    for i in range(a.forwards + warm_fwd):
        for k, (m, _, _, one, _) in arms.items():
            t = _forward(m, one)
            if i >= warm_fwd:
                fwd[k].append(t)
    batch = "4" if a.tiny else "64"
    print(f"| config | L | H | training step (batch {batch}), median ms | forward (batch 1), p50 / p99 ms |")
    print("|---|---|---|---|---|")
    for k, c in cfgs.items():
        f = 1e3 * np.array(fwd[k])
        print(f"| {k} | {c.features.seq_len} | {c.features.horizon} | {1e3 * np.median(step[k]):.1f} | "
              f"{np.percentile(f, 50):.2f} / {np.percentile(f, 99):.2f} |")


if __name__ == "__main__":
    main()
