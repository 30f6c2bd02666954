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
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator

from tipcast.estimators.base import Estimator
from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.io import write_json
from tipcast.kinematics.schema import FRAME_RATE_HZ
from tipcast.kinematics.splits import Split
from tipcast.network import CONDITIONS
from tipcast.protocol.metrics import GAP_BINS
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import DEFAULT_SCALE_POWER, BoundConfig, ConformalBound
from tipcast.safety.conformal import calibrate
from tipcast.safety.governor import Limits
from tipcast.validation import FileSchema, Finite, Fraction, NonNegative, Positive, checked, read_capped

#: trace seeds of the calibration streams (user C, all nine conditions): disjoint from the test seeds 0..K-1
#: and the fitting seed 0, as ``tipcast.safety`` calibrates (experiments/bound_calibration)
CAL_SEEDS = tuple(range(100, 105))
CALIBRATION_FORMAT = "tipcast-calibration-v1"
CALIBRATION_FILE = "calibration.json"
#: a calibration file is a few kB; one larger than this is not one (read with this cap)
MAX_CALIBRATION_BYTES = 1 << 20
#: the largest conformal quantile taken: a score is metres over σ^β · k^ρ (σ ≥ ~1e-5 m), so real ones are
#: far below; 1e308 (an overflow) or 1e30 is a damaged file, and would make the governor hold forever
MAX_QUANTILE = 1e6
#: the online update's horizon allocates (H, H, 6) tables: 60 is shipped, more than 20 s of ticks is absurd
MAX_FEEDBACK_HORIZON = 600
N_BINS = len(GAP_BINS)

Quantile = Annotated[float, Field(gt=0, le=MAX_QUANTILE, allow_inf_nan=False)]
Exponent = Annotated[float, Field(ge=0, le=4, allow_inf_nan=False)]
PerBin = Annotated[list[Exponent], Field(min_length=N_BINS, max_length=N_BINS)]


class BoundSchema(FileSchema):
    """``ConformalBound.to_dict`` as a calibration file stores it (pydantic validates every field before
    ``from_dict`` sees it): radii finite and positive, one quantile per GAP_BINS bin, the bins GAP_BINS in
    order (their edges are then increasing). The quantiles are of a *normalised* score (β differs per bin),
    so they need not grow with k and are not asked to (a real calibration's 31+ quantile is below 21-30's)."""

    kind: Literal["mondrian-normalised-conformal"] = "mondrian-normalised-conformal"
    alpha: Fraction
    gamma: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
    power: Exponent | PerBin
    k_power: Exponent = 0.0
    carry: bool = True
    gain: NonNegative
    tau: Positive
    lam: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)]
    feedback_horizon: Annotated[int, Field(ge=1, le=MAX_FEEDBACK_HORIZON)]
    feedback: Literal["reference", "own"] = "reference"
    scale_power: Exponent | PerBin = 0.0
    scale_horizon: Annotated[int, Field(ge=0, le=MAX_FEEDBACK_HORIZON)] = 0
    theta_at_anchor: bool = False
    bins: list[str]
    quantiles: Annotated[list[Quantile], Field(min_length=N_BINS, max_length=N_BINS)]
    ref_quantiles: Annotated[list[Quantile], Field(min_length=N_BINS, max_length=N_BINS)] | None = None
    sigma_default: Annotated[list[Positive], Field(min_length=2, max_length=2)]
    rate_hz: Annotated[float, Field(gt=0, le=1e6, allow_inf_nan=False)] = FRAME_RATE_HZ  # older files: 30 Hz

    @field_validator("bins")
    @classmethod
    def _gap_bins(cls, v: list[str]) -> list[str]:
        expected = [label for label, _, _ in GAP_BINS]
        if v != expected:
            raise ValueError(f"bins {v} differ from the protocol's GAP_BINS {expected}")
        return v

    @model_validator(mode="after")
    def _head(self) -> BoundSchema:
        sp = [self.scale_power] if isinstance(self.scale_power, float) else self.scale_power
        if any(x > 0 for x in sp) and self.scale_horizon < 1:
            raise ValueError("scale_power > 0 needs scale_horizon >= 1 (the error head's steps)")
        return self


Arm2 = Annotated[list[Positive], Field(min_length=2, max_length=2)]
Box6 = Annotated[list[Finite], Field(min_length=6, max_length=6)]


class LimitsSchema(FileSchema):
    """``Limits.to_dict``: per-arm step, speed, acceleration (> 0), the workspace box (hi > lo) and the rate
    of the ticks (older files have none: JIGSAWS' 30 Hz)."""

    step: Arm2
    speed: Arm2
    accel: Arm2
    lo: Box6
    hi: Box6
    rate_hz: Annotated[float, Field(gt=0, le=1e6, allow_inf_nan=False)] = FRAME_RATE_HZ

    @model_validator(mode="after")
    def _box(self) -> LimitsSchema:
        bad = [i for i, (a, b) in enumerate(zip(self.lo, self.hi, strict=True)) if not b > a]
        if bad:
            raise ValueError(f"hi must exceed lo in every coordinate, not in {bad}")
        return self


class CalibrationFile(FileSchema):
    """A ``calibration.json`` (``save_calibration``); ``limits`` only where the governor's were stored."""

    format: Literal["tipcast-calibration-v1"]
    # where it was calibrated: documentation, not read (a hand-made calibration may leave it out)
    task: str | None = None
    calibration_users: list[str] | None = None
    conditions: list[str] | None = None
    seeds: list[int] | None = None
    bound: BoundSchema
    limits: LimitsSchema | None = None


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
    bound = ConformalBound(ref.gain_, ref.tau_, config, rate_hz=split.val[0].rate_hz)
    return calibrate(bound, cal, est)


def save_calibration(path: Path | str, bound: ConformalBound, task: str, split: Split,
                     seeds: Sequence[int] = CAL_SEEDS) -> Path:
    """Write a calibration file (atomically): the bound and where it was calibrated (``seeds``: the
    calibration streams' trace seeds, as given to ``calibrate_bound``)."""
    doc = {"format": CALIBRATION_FORMAT, "task": task, "calibration_users": list(split.users.val),
           "conditions": list(CONDITIONS), "seeds": [int(s) for s in seeds], "bound": bound.to_dict()}
    # written as calibrated, even where ``load_calibration`` will refuse it (a bin with too few calibration
    # scores has an infinite quantile): the benchmark's cache then calibrates again, a checkpoint's
    # calibration.json is refused by name at its first use
    return write_json(doc, path)


def load_calibration(path: Path | str) -> tuple[ConformalBound, dict[str, Any]]:
    """The bound of a calibration file and its metadata. A file that is not a regular file, too large,
    not JSON or not ``CalibrationFile`` raises one ``ValueError`` line naming the file and the field."""
    path = Path(path)
    data, _ = read_capped(path, MAX_CALIBRATION_BYTES, "calibration file")
    if len(data) > MAX_CALIBRATION_BYTES:
        raise ValueError(f"{path}: not a usable calibration file: larger than {MAX_CALIBRATION_BYTES} bytes")
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise ValueError(f"{path}: not a usable calibration file: not JSON ({' '.join(str(e).split())})"
                         ) from None
    checked(CalibrationFile, doc, str(path), "calibration file")
    return bound_from_dict(doc["bound"], str(path)), doc


def bound_from_dict(d: Any, source: str) -> ConformalBound:
    """``ConformalBound.from_dict`` of a bound read back from ``source`` (a calibration or a pipeline file),
    validated first (``BoundSchema``): one ``ValueError`` line naming the source and the field."""
    checked(BoundSchema, d, source, "bound")
    try:  # what the schema cannot see (e.g. a combination the constructor refuses) is still one line
        return ConformalBound.from_dict(d)
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{source}: not a usable bound: {e}") from None


def limits_from_dict(d: Any, source: str) -> Limits:
    """``Limits.from_dict`` of limits read back from ``source``, validated first (``LimitsSchema``)."""
    checked(LimitsSchema, d, source, "set of governor limits")
    return Limits.from_dict(d)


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
    return limits_from_dict(doc["limits"], "calibration file") if doc.get("limits") is not None else None
