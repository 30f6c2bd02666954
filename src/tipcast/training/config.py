"""Training configuration: one validated pydantic model, read from JSON or TOML (``tipcast train --config``).

Every option has its default and its bounds here (the model's own parameters in ``tipcast.models.params``,
the feature switches in ``FeatureConfig``, the objective's weights in ``ObjectiveConfig``); unknown keys are
errors. A bad value gives one ``ValueError`` line naming the source (file, checkpoint, profile) and the
field. Stored in checkpoints as a plain dict (``to_dict``), so ``torch.load(weights_only=True)`` reads it.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from tipcast.models.params import Params, validated
from tipcast.network import CONDITIONS
from tipcast.neural.features import FeatureConfig
from tipcast.neural.registry import MODEL_NAMES, model_params
from tipcast.objectives import ObjectiveConfig

ALL_CONDITIONS = ("c1", "c2", "c3", "c4", "c5", "c6", "b1", "b2", "b3")


class TrainConfig(Params):
    """Everything a training run depends on (besides the data)."""

    model: str = "informer"
    #: overrides of the model's parameters (sizes, dropout, attention, ...; ``tipcast.models.params``)
    model_params: dict[str, Any] = Field(default_factory=dict)
    features: FeatureConfig = Field(default_factory=FeatureConfig)
    seed: int = Field(0, ge=0)  # numpy seeds must be >= 0
    # optimisation
    lr: float = Field(2e-3, ge=0)  # 0 is allowed: the "stage-alone" ablation trains nothing on purpose
    weight_decay: float = Field(1e-4, ge=0)
    batch_size: int = Field(64, ge=1)
    #: the run's budget: optimisation steps (deterministic, whatever the machine's load)
    max_steps: int = Field(3000, ge=1)
    #: wall-clock safety cap of the whole run (resumes included); when it bites, the result says
    #: ``stopped_by = "time"`` and the run is no longer reproducible
    max_minutes: float = Field(15.0, gt=0)
    warmup_steps: int = Field(200, ge=0)
    schedule: Literal["cosine", "step", "constant"] = "cosine"
    step_gamma: float = Field(0.5, gt=0)  # "step": multiply the lr by this at 1/2 and 3/4 of max_steps
    grad_clip: float = Field(1.0, ge=0)  # 0: no clipping
    # data: a fresh loss trace per (trial, condition) every epoch, from these training conditions
    train_conditions: tuple[str, ...] = Field(ALL_CONDITIONS, min_length=1)
    # validation (user C only): fixed traces, seeds 0..val_traces-1
    val_conditions: tuple[str, ...] = Field(ALL_CONDITIONS, min_length=1)
    val_traces: int = Field(1, ge=1)
    eval_every: int = Field(250, ge=1)
    patience: int = Field(6, ge=1)  # evaluations without improvement before stopping early
    # objective terms for tipcast.objectives (empty: position MSE on lost horizon steps only); the study's
    # encoder loss is {"mode": "split", "w_enc": w}: the trainer then passes the encoder latents of each
    # lossy window and of the same window without loss (informer only)
    objective: dict[str, Any] = Field(default_factory=dict)
    projection: bool = False
    #: sets of training traces (all training conditions each) the closed-form linear stage is fitted on
    linear_traces: int = Field(3, ge=1)
    #: replay speeds of extra copies of every training trial (``tipcast.kinematics.augment``; empty: none)
    speed_augment: tuple[float, ...] = ()
    #: torch intra-op threads (at most the usable cores); None: the cores this process may use but one
    #: (``tipcast.training.threads``)
    num_threads: int | None = Field(None, ge=1)

    @field_validator("model")
    @classmethod
    def _known_model(cls, v: str) -> str:
        if v not in MODEL_NAMES:
            raise ValueError(f"unknown model {v!r}; expected one of {', '.join(MODEL_NAMES)}")
        return v

    @field_validator("train_conditions", "val_conditions")
    @classmethod
    def _known_conditions(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        bad = [c for c in v if c not in CONDITIONS]
        if bad:
            raise ValueError(f"unknown condition(s) {bad}; expected some of {', '.join(CONDITIONS)}")
        return v

    @field_validator("speed_augment")
    @classmethod
    def _speeds(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(not 0.25 <= x <= 4.0 for x in v):
            raise ValueError(f"speed_augment: every factor must be in [0.25, 4], got {list(v)}")
        return v

    @model_validator(mode="after")
    def _nested(self) -> TrainConfig:
        # the free-form dicts are validated by their own schemas (stored as given, so config.json and the
        # checkpoints keep the user's overrides, not every default)
        model_params(self.model, self.model_params)
        validated(ObjectiveConfig, self.objective, "objective")
        if self.uses_encoder_loss and self.model != "informer":
            raise ValueError(f"objective.w_enc: the encoder loss needs the informer's encoder; model "
                             f"{self.model!r} has none")
        return self

    @property
    def uses_encoder_loss(self) -> bool:
        """The objective has the study's encoder term (split mode, w_enc > 0): training needs the latents."""
        o = ObjectiveConfig(**self.objective)
        return o.mode == "split" and o.w_enc > 0

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "config") -> TrainConfig:
        return validated(cls, d, source)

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
        try:
            text = path.read_text(encoding="utf-8")
            d = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
        except (OSError, UnicodeDecodeError) as e:
            raise ValueError(f"{path}: cannot read training config: {e}") from None
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
            raise ValueError(f"{path}: cannot parse training config: {e}") from None
        return cls.from_dict(d, source=str(path))

    def with_overrides(self, source: str = "config", **kw: Any) -> TrainConfig:
        """A copy with the given fields replaced (``None`` = keep), validated again."""
        d = self.to_dict()
        d.update({k: v for k, v in kw.items() if v is not None})
        return TrainConfig.from_dict(d, source=source)
