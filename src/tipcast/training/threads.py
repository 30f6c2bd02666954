"""Torch's thread counts for training, chosen from the cores this process may use.

torch's defaults count the machine's cores (``std::thread::hardware_concurrency``), not the ones this
process is allowed to run on (a ``taskset`` / cgroup / Slurm allocation), and add an inter-op pool of as
many threads again. Every intra-op op is a fork-join over all its threads, and libgomp's threads spin while
they wait: when another process holds one of the cores, each op waits for the thread that shares a core
with it. On the shared 2-core machine, 2 threads trained at ~0.3 steps/s where 1 thread did ~3.8
(``experiments/train_threads``). So by default training leaves one usable core (``os.sched_getaffinity``)
to the rest of the machine, and the inter-op pool has one thread (training runs one op at a time).
``--threads`` overrides; with 2 or more on a shared machine, ``OMP_WAIT_POLICY=PASSIVE`` in the environment
(it must be set before torch is imported, which a library cannot promise) avoids most of the spinning.
"""

from __future__ import annotations

import contextlib
import os

import torch


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity), or the machine's count where the OS has none."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # macOS, Windows: no affinity call
        return os.cpu_count() or 1


def default_threads() -> int:
    """The intra-op threads of a training run when none are asked for: the usable cores but one (>= 1)."""
    return max(1, usable_cores() - 1)


def configure_threads(requested: int | None = None) -> int:
    """Set torch's intra-op threads (``requested``, capped at the usable cores; their count when None) and
    one inter-op thread; returns the intra-op count set."""
    n = min(requested, usable_cores()) if requested is not None else default_threads()
    torch.set_num_threads(n)
    # torch allows this once, before any inter-op work: a second run in the same process keeps the first's
    with contextlib.suppress(RuntimeError):
        torch.set_num_interop_threads(1)
    return n
