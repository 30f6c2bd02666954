"""Checkpoints: plain dicts of tensors, numbers, strings and lists, written atomically.

Everything needed to rebuild the estimator (model name + constructor parameters, feature config,
normalisation stats, prior) is stored as plain data, never as pickled objects, so loading uses
``torch.load(weights_only=True)``: a checkpoint cannot run code. What it loads is then validated by
pydantic against ``CheckpointFile`` (``tipcast.validation``): the keys every reader needs, the weights
finite, the normalisation statistics finite and of their shapes; a checkpoint that fails is one
``CheckpointError`` line naming the file and the field (exit code 2 in the CLI), never a ``KeyError``
deep in a reader. The weights' shapes are checked against the model the config builds
(``load_weights``).
"""

from __future__ import annotations

import pickle
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import torch
from pydantic import ConfigDict, Field, field_validator, model_validator
from torch import nn

from tipcast.io import atomic_path
from tipcast.neural.registry import MODEL_NAMES
from tipcast.validation import FileSchema, Finite, NonNegative, Positive, checked

FORMAT = "tipcast-neural-v1"
BEST, LAST = "best.pt", "last.pt"
ZIP_MAGIC = b"PK\x03\x04"  # torch.save writes a zip archive (since torch 1.6)
#: the study's checkpoints are ~1 MB (optimiser state included); one over this is not one
MAX_CHECKPOINT_BYTES = 512 << 20


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used; the message names the file and what is wrong with it."""


Six = Annotated[list[Finite], Field(min_length=6, max_length=6)]
SixPositive = Annotated[list[Positive], Field(min_length=6, max_length=6)]
Three = Annotated[list[Finite], Field(min_length=3, max_length=3)]


class StatsSchema(FileSchema):
    """``FeatureStats.to_dict``: what the network's inputs are divided by must be finite and > 0 (the
    network channels' spreads may be ~0: they are floored where used, ``NET_STD_FLOOR``). Fields absent
    from older checkpoints take ``FeatureStats``' defaults."""

    # exactly FeatureStats' fields (it is built from them); an absent one takes FeatureStats' default, an
    # explicit null is refused (the None defaults are not validated, a given value is)
    model_config = ConfigDict(strict=True, extra="forbid")

    pos_scale: SixPositive
    vel_mean: Six
    vel_std: SixPositive
    net_mean: Three = None  # type: ignore[assignment]
    net_std: Annotated[list[NonNegative], Field(min_length=3, max_length=3)] = None  # type: ignore[assignment]
    err_sigma: SixPositive = None  # type: ignore[assignment]
    target_scale: list[SixPositive] = None  # type: ignore[assignment]
    mpos_scale: SixPositive = None  # type: ignore[assignment]
    mvel_mean: Six = None  # type: ignore[assignment]
    mvel_std: SixPositive = None  # type: ignore[assignment]
    pdiff_scale: SixPositive = None  # type: ignore[assignment]
    mdiff_scale: SixPositive = None  # type: ignore[assignment]


class PriorSchema(FileSchema):
    """``DampedPrior.to_dict``."""

    gain: NonNegative
    tau: Positive


class ProjectionSchema(FileSchema):
    """``projection_params``: the constraint projection's workspace box (hi > lo) and per-tick step."""

    box_lo: Six
    box_hi: Six
    eps_sync: SixPositive

    @model_validator(mode="after")
    def _box(self) -> ProjectionSchema:
        if not all(b > a for a, b in zip(self.box_lo, self.box_hi, strict=True)):
            raise ValueError("box_hi must exceed box_lo in every coordinate")
        return self


class RecordingSchema(FileSchema):
    """What the checkpoint was trained on: the rate (Hz), the units, the datasets (name, path, sha256...)."""

    rate_hz: Positive
    units: dict[str, str]
    datasets: list[dict[str, Any]] = []


#: a checkpoint written before it recorded its rate was trained on JIGSAWS' (or the synthetic set's) 30 Hz
LEGACY_RATE_HZ = 30.0


class CheckpointFile(FileSchema):
    """What every reader of a checkpoint needs (``NeuralEstimator.from_checkpoint``, export, the trainer's
    resume reads more: ``RESUME_KEYS``). The model's parameters and the config are validated by their own
    schemas where the model is built (``build_model``, ``FeatureConfig.from_checkpoint_dict``)."""

    format: Literal["tipcast-neural-v1"]
    model_name: str
    model_params: dict[str, Any]
    model_state: dict[str, torch.Tensor]
    config: dict[str, Any]
    stats: StatsSchema
    prior: PriorSchema
    tasks: list[str] | None = None
    error_head: dict[str, Any] | None = None
    projection: ProjectionSchema | None = None
    recording: RecordingSchema | None = None

    @field_validator("model_name")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in MODEL_NAMES:
            raise ValueError(f"unknown model {v!r}; expected one of {', '.join(MODEL_NAMES)}")
        return v

    @field_validator("model_state")
    @classmethod
    def _finite(cls, v: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        for name, t in v.items():
            if t.is_floating_point() and not bool(torch.isfinite(t).all()):
                raise ValueError(f"weight {name!r} has NaN or infinite values")
        return v


#: what ``last.pt`` must hold besides ``CheckpointFile`` for a run to resume from it
RESUME_KEYS = ("optim_state", "sched_state", "step", "epoch", "elapsed_s", "best_score", "best_step",
               "bad_evals", "history")


def build_with_weights(build: Callable[[], nn.Module], state: dict[str, torch.Tensor], path: Path | str
                       ) -> nn.Module:
    """``build()`` with ``state`` loaded. The model is built first on torch's meta device (shapes only, no
    memory): a config whose model has other weights than the file (a forged ``d_model`` of a million would
    otherwise allocate terabytes before any check) is a ``CheckpointError`` naming the first difference
    before a byte is allocated; the model then takes as much memory as its weights in the file."""
    try:
        with torch.device("meta"):
            probe = build()
    except (TypeError, RuntimeError, OverflowError) as exc:  # a size torch cannot even describe (2^70)
        raise CheckpointError(f"{path}: its config describes no buildable model ({type(exc).__name__}: "
                              f"{' '.join(str(exc).split())[:200]})") from None
    expected = {k: tuple(v.shape) for k, v in probe.state_dict().items()}
    found = {k: tuple(v.shape) for k, v in state.items()}
    if expected != found:
        name = next(k for k in sorted(set(expected) | set(found)) if expected.get(k) != found.get(k))
        raise CheckpointError(f"{path}: the weights do not fit the model its config builds (first: {name!r} "
                              f"is {found.get(name, 'missing')} in the file, {expected.get(name, 'absent')} "
                              f"in the model)")
    model = build()
    load_weights(model, state, path)
    return model


def load_weights(model: nn.Module, state: dict[str, torch.Tensor], path: Path | str) -> None:
    """``model.load_state_dict(state)``; weights of other names or shapes than the model the checkpoint's
    config builds are a ``CheckpointError`` naming the first mismatch (torch's own message is a paragraph)."""
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        lines = [" ".join(x.split()) for x in str(exc).splitlines()[1:] if x.strip()]
        raise CheckpointError(f"{path}: the weights do not fit the model its config builds "
                              f"({lines[0] if lines else 'state_dict mismatch'})") from None


def save_checkpoint(path: Path | str, payload: dict[str, Any]) -> None:
    """Write ``payload`` to ``path`` atomically (a crash mid-write leaves the old file intact)."""
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, **payload}, tmp)


def _first_sentence(exc: Exception) -> str:
    """``Type: first sentence`` of an exception, on one line."""
    text = " ".join(str(exc).split(". ")[0].split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _unreadable(path: Path, exc: Exception) -> CheckpointError:
    """One line saying why ``torch.load`` could not read ``path`` (torch's own messages run to a paragraph
    and, for a damaged file, do not name it)."""
    if isinstance(exc, pickle.UnpicklingError):
        # weights_only refused an instruction or a global: random bytes, or a pickle that would run code
        detail = str(exc).rpartition("WeightsUnpickler error:")[2].split("Check the documentation")[0]
        detail = " ".join(detail.split()) or "unsupported content"
        return CheckpointError(f"{path}: not a tipcast checkpoint: the weights-only loader refused it "
                               f"({detail})")
    with open(path, "rb") as f:
        zipped = f.read(len(ZIP_MAGIC)) == ZIP_MAGIC
    if zipped:
        return CheckpointError(f"{path}: truncated or corrupt checkpoint: its zip archive cannot be read "
                               f"({_first_sentence(exc)})")
    return CheckpointError(f"{path}: not a tipcast checkpoint: torch.load cannot read it "
                           f"({_first_sentence(exc)})")


def load_checkpoint(path: Path | str) -> dict[str, Any]:
    """Load a checkpoint file, or ``best.pt`` inside a run directory.

    A missing file is a ``FileNotFoundError``; an empty, truncated, foreign or refused one a
    ``CheckpointError`` (a ``ValueError``) naming the path and what is wrong.
    """
    path = Path(path)
    if path.is_dir():
        path = path / BEST
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read the checkpoint: {exc.strerror}") from exc
    if size == 0:
        raise CheckpointError(f"{path}: empty file, not a checkpoint (an interrupted copy?)")
    if size > MAX_CHECKPOINT_BYTES:
        raise CheckpointError(f"{path}: {size} bytes, larger than any tipcast checkpoint "
                              f"({MAX_CHECKPOINT_BYTES} at most)")
    try:
        with warnings.catch_warnings():
            # torch warns about any pickle protocol but its own before refusing or reading the file
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except PermissionError as exc:
        raise CheckpointError(f"{path}: cannot read the checkpoint: {exc.strerror}") from exc
    except Exception as exc:  # torch raises any of EOFError, RuntimeError, OSError, KeyError, IndexError, ...
        raise _unreadable(path, exc) from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = f"format {payload.get('format')!r}" if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint ({found})")
    try:
        checked(CheckpointFile, payload, str(path), "checkpoint")
    except ValueError as exc:
        raise CheckpointError(str(exc)) from None
    return payload


def trained_rate(payload: dict[str, Any]) -> float:
    """The rate (Hz) a loaded checkpoint was trained at (``LEGACY_RATE_HZ`` when it does not say)."""
    rec = payload.get("recording")
    return float(rec["rate_hz"]) if isinstance(rec, dict) else LEGACY_RATE_HZ


def check_rate(path: Path | str, trained_hz: float, data_hz: float,
               fix: str = "give --resample to resample the data to {hz} Hz") -> None:
    """A ``CheckpointError`` when data at ``data_hz`` meet a model trained at ``trained_hz``: its velocity
    gains, windows and horizons are in ticks of its own rate, so at another rate it would be silently
    wrong. ``fix`` (``{hz}``: the trained rate) says what to do instead."""
    if abs(trained_hz - data_hz) > 1e-6 * trained_hz:
        raise CheckpointError(f"{path}: trained at {trained_hz:g} Hz, the data are at {data_hz:g} Hz; "
                              f"{fix.format(hz=f'{trained_hz:g}')}")


def check_resumable(payload: dict[str, Any], path: Path | str) -> dict[str, Any]:
    """``payload`` (a loaded ``last.pt``) if it holds what resuming reads, else a ``CheckpointError``."""
    missing = [k for k in RESUME_KEYS if k not in payload]
    if missing:
        raise CheckpointError(f"{path}: not a resumable checkpoint: missing {', '.join(missing)} (train "
                              f"into a fresh --out directory, or --force-new to start this one over)")
    return payload
