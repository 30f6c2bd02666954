"""What ``combined_prior.py`` and ``combined_stacking.py`` share: their command line and the paired scoring
loop (each rule's lost-step squared error, the bare network's and damped velocity's, on the same streams)."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from tipcast.estimators.combined import CombinedEstimator
from tipcast.network.stream import ReceivedStream

CONDS = ("c1", "c2", "c3", "c4", "c5", "c6", "b1", "b2", "b3")


def parser(doc: str) -> argparse.ArgumentParser:
    """The options both scripts take: --data, --runs (comma-separated run directories), --traces."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--runs", default="runs/kt_s0", help="comma-separated run directories")
    ap.add_argument("--traces", type=int, default=3)
    return ap


def paired_sse(ces: dict[str, CombinedEstimator], streams: Iterable[ReceivedStream],
               each: Callable[[dict[str, Any]], None] | None = None) -> dict[str, float]:
    """Lost-step squared error of every rule in ``ces``, of the bare network ("bare") and of damped velocity,
    summed over ``streams``. The candidates' work (``_pieces``) runs once per stream, for the first rule's
    estimator: the rules differ only in how they weigh the same pieces; ``each(pieces)`` sees every stream's.
    """
    first = next(iter(ces.values()))
    sse = dict.fromkeys([*ces, "bare", "damped velocity"], 0.0)
    for s in streams:
        p = first._pieces(first.__dict__, s)
        if each is not None:
            each(p)
        sse["bare"] += float(((p["outs"][:, 0] - p["truth"]) ** 2).sum())
        sse["damped velocity"] += float(((p["outs"][:, 1] - p["truth"]) ** 2).sum())
        for name, ce in ces.items():
            sse[name] += float(((ce._combine_lost(p) - p["truth"]) ** 2).sum())
    return sse


def ratio(sse: dict[str, float], name: str) -> str:
    """``name``'s lost-step RMSE over the bare network's, as the tables print it."""
    return f"{np.sqrt(sse[name] / sse['bare']):.3f}"
