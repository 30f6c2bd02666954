"""Does `tipcast train` keep its speed when one busy process shares the machine? (issue 28, item 8)

Each measurement is a fresh Python process (an OpenMP environment variable only counts if it is set before
torch is imported) that trains the default Informer for ``--steps`` optimisation steps on the built-in
synthetic data and reports the trainer's own steps/s. It runs once alone and once beside
``python -c "while True: pass"`` (started just before, killed just after), back to back, for every thread
setting and repetition, so a change in the machine's load hits both sides of a pair alike.

    nice -n 10 python experiments/train_threads/run.py --out docs/results/train_threads/results.json

``--tiny`` (the test suite) runs one setting for a handful of steps.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

# name -> (extra environment, num_threads given to the trainer or None for its default)
SETTINGS: dict[str, tuple[dict[str, str], int | None]] = {
    # what `tipcast train` does now when --threads is not given (tipcast.training.threads)
    "new": ({}, None),
    # the old default with libgomp's threads sleeping instead of spinning while they wait
    "passive-2": ({"TIPCAST_OLD_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}, 2),
    # what main did before: 2 intra-op threads (TrainConfig's old default) and torch's own inter-op pool
    "old-2": ({"TIPCAST_OLD_THREADS": "1"}, 2),
}

CHILD = r"""
import json, os, sys, tempfile, time
steps, threads = int(sys.argv[1]), (None if sys.argv[2] == "none" else int(sys.argv[2]))
import torch
from tipcast.kinematics import split_by_user, synthetic_task
from tipcast.training import TrainConfig, train
import tipcast.training.trainer as trainer
if os.environ.get("TIPCAST_OLD_THREADS"):
    # main before the fix: torch.set_num_threads(cfg.num_threads) and nothing else
    trainer.configure_threads = lambda n: (torch.set_num_threads(n), n)[1]
# the loop's rate between its 5th and last step: batch building + optimisation, not the setup (data, the
# closed-form linear stage) nor the final validation, which a longer run amortises
stamps, sgd_step = [], trainer._sgd_step
def timed_step(*a, **k):
    stamps.append(time.perf_counter())
    return sgd_step(*a, **k)
trainer._sgd_step = timed_step
split = split_by_user(synthetic_task(seed=0))
cfg = TrainConfig(max_steps=steps, eval_every=steps, val_conditions=("c3",), linear_traces=1,
                  max_minutes=30.0, num_threads=threads)
with tempfile.TemporaryDirectory() as d:
    res = train(cfg, split.train, split.val, d, resume=False, progress=False)
warm = min(5, len(stamps) - 2)
loop = (len(stamps) - 1 - warm) / (stamps[-1] - stamps[warm])
print(json.dumps({"steps_per_s": loop, "trainer_steps_per_s": res.steps_per_s,
                  "intra_op": torch.get_num_threads(), "inter_op": torch.get_num_interop_threads()}))
"""


def measure(steps: int, env_extra: dict[str, str], threads: int | None) -> dict:
    env = {**os.environ, **env_extra}
    for k in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "GOMP_SPINCOUNT"):
        if k not in env_extra:
            env.pop(k, None)
    arg = "none" if threads is None else str(threads)
    out = subprocess.run([sys.executable, "-c", CHILD, str(steps), arg], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def busy_process() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def load() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def save(path: Path | None, steps: int, rows: list[dict]) -> None:
    """Written after every row, so a run stopped early keeps what it measured."""
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"command": "python " + " ".join(sys.argv), "steps": steps, "cores": len(os.sched_getaffinity(0)),
           "note": "the machine was shared with other jobs while measuring: see uptime_before/after",
           "results": rows}
    path.write_text(json.dumps(doc, indent=1) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--settings", default=",".join(SETTINGS), help="comma-separated names of SETTINGS")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--tiny", action="store_true", help="one setting, a few steps (the test suite)")
    a = ap.parse_args()
    names = ["new"] if a.tiny else [s for s in a.settings.split(",") if s]
    steps, reps = (8, 1) if a.tiny else (a.steps, a.reps)
    rows = []
    for rep in range(reps):
        for name in names:
            env_extra, threads = SETTINGS[name]
            before = load()
            alone = measure(steps, env_extra, threads)
            hog = busy_process()
            try:
                time.sleep(0.5)
                busy = measure(steps, env_extra, threads)
            finally:
                hog.kill()
                hog.wait()
            row = {"setting": name, "rep": rep, **{f"alone_{k}": v for k, v in alone.items()},
                   "busy_steps_per_s": busy["steps_per_s"],
                   "ratio": busy["steps_per_s"] / alone["steps_per_s"], "uptime_before": before,
                   "uptime_after": load()}
            rows.append(row)
            print(f"{name:10s} rep {rep}: alone {alone['steps_per_s']:6.2f}  beside busy "
                  f"{busy['steps_per_s']:6.2f} steps/s  ({100 * row['ratio']:5.1f} %)  "
                  f"[{alone['intra_op']} intra / {alone['inter_op']} inter]  {row['uptime_after']}",
                  flush=True)
            save(a.out, steps, rows)
    print("\n| setting | rep | alone steps/s | beside busy steps/s | kept % | load before |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['setting']} | {r['rep']} | {r['alone_steps_per_s']:.2f} | {r['busy_steps_per_s']:.2f} | "
              f"{100 * r['ratio']:.0f} | {r['uptime_before'].split('load average: ')[-1]} |")


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # unwind: the busy process is killed in `finally`
    main()
