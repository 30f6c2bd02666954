"""Where an error bound is calibrated, and the calibration file that travels with a checkpoint.

One procedure for offline evaluation (``tipcast evaluate --intervals``), training (``tipcast train`` writes
``calibration.json`` beside ``best.pt`` for the task it trained on) and the live demo: split conformal on the
validation users' fresh traces of all nine conditions (seeds ``CAL_SEEDS``), never on the test users, with
damped velocity fitted on the training streams as the shadow reference of every estimator.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tipcast.estimators.base import Estimator
from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.io import write_json
from tipcast.kinematics.splits import Split
from tipcast.network import CONDITIONS
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import DEFAULT_SCALE_POWER, BoundConfig, ConformalBound
from tipcast.safety.conformal import calibrate
from tipcast.safety.governor import Limits

#: trace seeds of the calibration streams (user C, all nine conditions): disjoint from the test seeds 0..K-1
#: and the fitting seed 0, as ``tipcast.safety`` calibrates (experiments/bound_calibration)
CAL_SEEDS = tuple(range(100, 105))
CALIBRATION_FORMAT = "tipcast-calibration-v1"
CALIBRATION_FILE = "calibration.json"


def reference(split: Split) -> DampedVelocity:
    """The bound's shadow reference: damped velocity fitted on the training streams, as ``evaluate`` fits it
    (the same law for every estimator, so the difficulty score does not depend on which one is bounded)."""
    return DampedVelocity().fit(fit_streams(split.train))


def calibrate_bound(est: Estimator, split: Split, alpha: float = 0.05,
                    seeds: Sequence[int] = CAL_SEEDS) -> ConformalBound:
    """``tipcast.safety.calibrate`` of ``est`` (fitted) on the validation users' fresh traces of every
    condition (trace ``seeds``, default ``CAL_SEEDS``; the benchmark's quick profile uses fewer); never on
    the test users."""
    if not split.val:
        raise ValueError("the bound is calibrated on the validation user, and this split has none")
    ref = reference(split)
    cal = [s for c in CONDITIONS for s in make_streams(split.val, c, seeds)]
    # an estimator with an error head gets its scales as a second difficulty score (DEFAULT_SCALE_POWER)
    steps = est.error_head_steps
    config = BoundConfig(alpha=alpha, scale_power=DEFAULT_SCALE_POWER if steps else 0.0, scale_horizon=steps)
    bound = ConformalBound(ref.gain_, ref.tau_, config)
    return calibrate(bound, cal, est)


def save_calibration(path: Path | str, bound: ConformalBound, task: str, split: Split,
                     seeds: Sequence[int] = CAL_SEEDS) -> Path:
    """Write a calibration file (atomically): the bound and where it was calibrated (``seeds``: the
    calibration streams' trace seeds, as given to ``calibrate_bound``)."""
    doc = {"format": CALIBRATION_FORMAT, "task": task, "calibration_users": list(split.users.val),
           "conditions": list(CONDITIONS), "seeds": list(seeds), "bound": bound.to_dict()}
    return write_json(doc, path)


def load_calibration(path: Path | str) -> tuple[ConformalBound, dict[str, Any]]:
    """The bound of a calibration file and its metadata; a bad file raises ValueError naming it."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
        if doc.get("format") != CALIBRATION_FORMAT:
            raise ValueError(f"format {doc.get('format')!r}, expected {CALIBRATION_FORMAT!r}")
        return ConformalBound.from_dict(doc["bound"]), doc
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a usable calibration file ({e})") from None


def checkpoint_calibration(checkpoint: Path | str) -> ConformalBound | None:
    """The ``calibration.json`` beside a checkpoint (run directory or ``.pt``), or None (one line on stderr:
    it will be calibrated on the fly)."""
    ck = Path(checkpoint)
    path = calibration_path(ck)
    if path.is_file():
        return load_calibration(path)[0]
    print(f"{ck}: no {CALIBRATION_FILE}; calibrating its bound on the fly on this task's validation user",
          file=sys.stderr)
    return None


def calibration_path(checkpoint: Path | str) -> Path:
    """``calibration.json`` in a run directory, or beside a checkpoint file."""
    p = Path(checkpoint)
    return (p if p.is_dir() else p.parent) / CALIBRATION_FILE


def calibration_limits(doc: dict[str, Any]) -> Limits | None:
    """The governor's limits a calibration file carries, if any (else they come from the training users)."""
    return Limits.from_dict(doc["limits"]) if doc.get("limits") is not None else None
