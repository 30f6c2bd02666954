"""Resume only the same run: a run directory's ``last.pt`` is continued only when it was started with the
configuration and the data asked for now.

What must be equal (``RESUME_FIELDS``, compared in this order so the message names the difference a user
most likely made: ``--seed`` first): the seed, the data (``data_fingerprint``: the tasks and a SHA-256 of
every training and validation trial's name, user and frames — another ``--data`` or ``--task`` differs),
the model and its parameters, the features, the objective, and every other field of ``TrainConfig`` but the
ones that say how long and how fast the run goes (``MAY_CHANGE``: a resumed run may be given more steps,
another wall-clock cap, other threads, evaluation interval or patience, as it always could). A difference
is a ``ValueError`` (exit code 2) naming the first field, its two values, and the way out (another
``--out``, or ``--force-new`` to start the directory over: ``clear_run``). Checkpoints written before the
fingerprint existed have no ``data``: only their configuration is compared.

The RNG states ``last.pt`` stores (``rng_state``) make the resumed run continue with the random numbers it
would have drawn (``tipcast.training.trainer``'s docstring).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tipcast.kinematics.trial import Trial
from tipcast.neural.checkpoint import BEST, LAST, check_resumable, load_checkpoint
from tipcast.training.config import TrainConfig

#: compared first, in this order (then every other field, alphabetically)
RESUME_FIELDS = ("seed", "data", "model", "model_params", "features", "objective")
#: what a resumed run may change: its budget and pace, not what it trains
MAY_CHANGE = frozenset({"max_steps", "max_minutes", "num_threads", "eval_every", "patience"})
#: what ``tipcast train --force-new`` removes before starting over
RUN_FILES = (LAST, BEST, "config.json", "history.json", "calibration.json", "pipeline.json")


def data_fingerprint(train_trials: Sequence[Trial], val_trials: Sequence[Trial]) -> dict[str, Any]:
    """The data a run trains and chooses on: its tasks and one SHA-256 over every trial's name, user and
    frames (a few ms per MB)."""
    h = hashlib.sha256()
    for part, trials in (("train", train_trials), ("val", val_trials)):
        for t in trials:
            h.update(f"{part}/{t.task}/{t.user}/{t.name}/{t.frames.shape}".encode())
            h.update(t.frames.tobytes())
    return {"tasks": sorted({t.task for t in train_trials}), "trials": len(train_trials) + len(val_trials),
            "sha256": h.hexdigest()}


def _first_difference(old: Any, new: Any, name: str) -> tuple[str, Any, Any] | None:
    """The first (dotted) field where ``old`` and ``new`` differ, with both values."""
    if isinstance(old, dict) and isinstance(new, dict):
        for k in dict.fromkeys([*old, *new]):  # in the stored order: the data's tasks before its hash
            d = _first_difference(old.get(k), new.get(k), f"{name}.{k}")
            if d is not None:
                return d
        return None
    if isinstance(old, list | tuple) and isinstance(new, list | tuple):
        old, new = list(old), list(new)
    return None if old == new else (name, old, new)


def resume_mismatch(stored: dict[str, Any], cfg: TrainConfig, data: dict[str, Any],
                    may_change: frozenset[str] = MAY_CHANGE) -> str | None:
    """What differs between a checkpoint's run (its ``config`` and ``data``) and the run asked for, as
    ``field: V there, W now``; None when it is the same run. ``may_change``: fields that are not compared."""
    old = TrainConfig.from_checkpoint_dict(stored["config"], source="the stored run").to_dict()
    new = cfg.to_dict()
    if stored.get("data") is not None:  # absent in checkpoints written before the fingerprint
        old["data"], new["data"] = stored["data"], data
    order = [*RESUME_FIELDS, *sorted((set(old) | set(new)) - set(RESUME_FIELDS) - may_change)]
    for key in order:
        d = _first_difference(old.get(key), new.get(key), key)
        if d is not None:
            field, was, now = d
            return f"{field}: {was!r} there, {now!r} now"
    return None


def resume_checkpoint(out_dir: Path | str, cfg: TrainConfig, data: dict[str, Any]) -> dict[str, Any] | None:
    """``out_dir/last.pt`` when it is a run of ``cfg`` on ``data`` (None when there is none); a run of
    anything else is a ``ValueError`` naming the first difference."""
    path = Path(out_dir) / LAST
    if not path.is_file():
        return None
    ck = check_resumable(load_checkpoint(path), path)
    diff = resume_mismatch(ck, cfg, data)
    if diff is not None:
        raise ValueError(f"{path} is a run with another configuration ({diff}); resuming it would mix the "
                         f"two: give another --out, or --force-new to start {out_dir} over")
    return ck


def rng_state() -> dict[str, Any]:
    """torch's and numpy's global RNG states as plain data (a tensor and lists: weights_only loading)."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    return {"torch": torch.get_rng_state(), "numpy": [kind, keys.tolist(), pos, has_gauss, cached]}


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached))


def clear_run(out_dir: Path | str) -> list[str]:
    """Remove a run directory's run files (``RUN_FILES``), so a new run starts with nothing of the old."""
    removed = []
    for name in RUN_FILES:
        p = Path(out_dir) / name
        if p.is_file():
            p.unlink()
            removed.append(name)
    return removed
