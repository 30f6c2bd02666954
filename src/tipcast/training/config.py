"""Training configuration: one dataclass, loadable from JSON or TOML (``tipcast train --config FILE``).

Stored in checkpoints as a plain dict (``to_dict``), so ``torch.load(weights_only=True)`` can read it back.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from tipcast.neural.features import FeatureConfig

ALL_CONDITIONS = ("c1", "c2", "c3", "c4", "c5", "c6", "b1", "b2", "b3")


@dataclass
class TrainConfig:
    """Everything a training run depends on (besides the data)."""

    model: str = "informer"
    #: keyword arguments of the model's constructor / config (sizes, dropout, attention, ...)
    model_params: dict[str, Any] = field(default_factory=dict)
    features: FeatureConfig = field(default_factory=FeatureConfig)
    seed: int = 0
    # optimisation
    lr: float = 2e-3
    weight_decay: float = 1e-4
    batch_size: int = 64
    max_steps: int = 3000
    max_minutes: float = 15.0  # wall-clock budget of the whole run (resumes included)
    warmup_steps: int = 200
    schedule: str = "cosine"  # cosine | step | constant
    step_gamma: float = 0.5  # "step": multiply the lr by this at 1/2 and 3/4 of max_steps
    grad_clip: float = 1.0
    # data: a fresh loss trace per (trial, condition) every epoch, from these training conditions
    train_conditions: tuple[str, ...] = ALL_CONDITIONS
    # validation (user C only): fixed traces, seeds 0..val_traces-1
    val_conditions: tuple[str, ...] = ALL_CONDITIONS
    val_traces: int = 1
    eval_every: int = 250
    patience: int = 6  # evaluations without improvement before stopping early
    # objective terms for tipcast.objectives (empty: position MSE on lost horizon steps only)
    objective: dict[str, Any] = field(default_factory=dict)
    projection: bool = False
    #: sets of training traces (all training conditions each) the closed-form linear stage is fitted on
    linear_traces: int = 3
    num_threads: int = 2

    def __post_init__(self) -> None:
        if isinstance(self.features, dict):
            self.features = FeatureConfig(**self.features)
        self.train_conditions = tuple(self.train_conditions)
        self.val_conditions = tuple(self.val_conditions)
        if self.schedule not in ("cosine", "step", "constant"):
            raise ValueError(f"schedule must be cosine, step or constant, got {self.schedule!r}")
        if self.batch_size < 1 or self.max_steps < 1 or self.eval_every < 1:
            raise ValueError("batch_size, max_steps and eval_every must be >= 1")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["train_conditions"] = list(self.train_conditions)
        d["val_conditions"] = list(self.val_conditions)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "config") -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{source}: unknown training option(s) {unknown}; known: {sorted(known)}")
        if isinstance(d.get("features"), dict):
            fknown = {f.name for f in fields(FeatureConfig)}
            bad = sorted(set(d["features"]) - fknown)
            if bad:
                raise ValueError(f"{source}: unknown feature option(s) {bad}; known: {sorted(fknown)}")
        return cls(**d)

    @classmethod
    def from_checkpoint_dict(cls, d: dict[str, Any], source: str = "checkpoint") -> TrainConfig:
        """The config stored in a checkpoint. Checkpoints written before a feature switch existed were
        trained without that feature, so a missing switch means off there (not the current default)."""
        d = dict(d)
        d["features"] = FeatureConfig.from_checkpoint_dict(d.get("features"), source=source)
        return cls.from_dict(d, source=source)

    @classmethod
    def load(cls, path: Path | str) -> TrainConfig:
        """Read a JSON (``.json``) or TOML (anything else) file."""
        path = Path(path)
        text = path.read_text()
        try:
            d = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
            raise ValueError(f"{path}: cannot parse training config: {e}") from e
        return cls.from_dict(d, source=str(path))

    def with_overrides(self, **kw: Any) -> TrainConfig:
        d = self.to_dict()
        d.update({k: v for k, v in kw.items() if v is not None})
        return TrainConfig.from_dict(d)
