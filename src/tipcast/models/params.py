"""The models' hyper-parameters as validated data: the ONE place where their defaults live.

Plain pydantic models, no torch: ``tipcast.neural.registry`` (which a report or a CLI listing the models
imports) reads them, and the torch modules (``InformerConfig``, the baselines) are built from them.
``Params`` is the base every tipcast config shares (``FeatureConfig``, ``TrainConfig``, ``ObjectiveConfig``
too): unknown keys are errors (``extra="forbid"``), and :func:`validated` turns pydantic's multi-line
report into one line naming the source (config file, checkpoint path) and each bad field.

Default sizes give every model a similar parameter count (75-90 k at c_in = 18, the Informer ~79 k; see
BENCHMARKS.md); they are the values every trained model of the study used.
"""

from __future__ import annotations

from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

P = TypeVar("P", bound=BaseModel)


# Upper bounds on every size: a checkpoint is read back from disk, and a forged e_layers = 10^7 would
# otherwise take hours to build even on the meta device (found by tests/test_readers_fuzz.py).
class Params(BaseModel):
    """Base of every tipcast config: unknown keys are errors, values are validated on assignment too."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (lists, numbers, strings): what checkpoints and config.json store."""
        return self.model_dump(mode="json")


def describe(err: ValidationError) -> str:
    """pydantic's report in one line: ``field: message; other.field: message``."""
    parts = []
    for e in err.errors(include_url=False):
        loc = ".".join(str(x) for x in e["loc"])
        # a validator's own ValueError: its message is enough; "Extra inputs are not permitted" says less
        msg = "unknown option" if e["type"] == "extra_forbidden" else e["msg"].removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts)


def validated(cls: type[P], data: Any, source: str) -> P:
    """``cls`` from ``data``, or a ``ValueError`` whose one line names ``source`` and the bad fields."""
    if not isinstance(data, dict):
        raise ValueError(f"{source}: expected a table of {cls.__name__} options, got {type(data).__name__}")
    try:
        return cls.model_validate(data)
    except ValidationError as e:
        raise ValueError(f"{source}: invalid {cls.__name__}: {describe(e)}") from None


class Shared(Params):
    """What every model gets: the closed-form linear stage under it (``tipcast.neural.linear_stage``)."""

    #: ticks the linear stage sees (0 = none; checkpoints without the key: 0, see ``NeuralEstimator``)
    linear_ticks: int = Field(16, ge=0, le=4096)
    #: extra taps of the linear stage, as lags before the anchor (each in [linear_ticks, seq_len - 1]);
    #: meant for a longer window and horizon (checkpoints without the key: none)
    linear_far: tuple[int, ...] = ()
    #: a second linear map for windows whose last ``linear_gate`` ticks all arrived (0 = one map;
    #: checkpoints without the key: 0)
    linear_gate: int = Field(0, ge=0, le=4096)

    @model_validator(mode="after")
    def _stage(self) -> Shared:
        if self.linear_ticks == 0 and (self.linear_far or self.linear_gate):
            raise ValueError("linear_far / linear_gate need the linear stage (linear_ticks > 0)")
        if any(j < 1 for j in self.linear_far):
            raise ValueError(f"linear_far: lags must be >= 1, got {list(self.linear_far)}")
        return self


def _heads_divide(d_model: int, n_heads: int, owner: str) -> None:
    if d_model % n_heads:
        raise ValueError(f"{owner}: d_model={d_model} not divisible by n_heads={n_heads}")


class InformerArch(Params):
    """The Informer's architecture (``InformerConfig`` adds the window geometry)."""

    d_model: int = Field(48, ge=1, le=8192)
    n_heads: int = Field(4, ge=1, le=64)
    e_layers: int = Field(2, ge=1, le=64)
    d_layers: int = Field(1, ge=1, le=64)
    d_ff: int = Field(96, ge=1, le=32768)
    attention: Literal["prob", "full"] = "prob"  # self-attention kind (cross-attention is always full)
    factor: float = Field(5.0, gt=0)  # c in u = ⌈c·ln L⌉
    dropout: float = Field(0.0, ge=0, lt=1)
    distil: bool = True
    pos_aware_lambda: float = Field(0.0, ge=0)  # λ1 of M_pos = M + λ1·eᵀWe (0: plain ProbSparse)
    err_dim: int = Field(6, ge=1, le=64)
    max_len: int = Field(512, ge=1, le=65536)  # size of the positional table

    @model_validator(mode="after")
    def _consistent(self) -> InformerArch:
        _heads_divide(self.d_model, self.n_heads, "informer")
        if self.pos_aware_lambda > 0 and self.attention != "prob":
            raise ValueError("informer: pos_aware_lambda > 0 needs attention='prob' (it ranks queries)")
        return self


class InformerParams(InformerArch, Shared):
    pass


class RecurrentParams(Shared):
    """RNN / LSTM / GRU (``RecurrentBaseline``); the width per cell gives similar parameter counts."""

    d_model: int = Field(64, ge=1, le=8192)
    n_layers: int = Field(2, ge=1, le=64)
    dropout: float = Field(0.0, ge=0, lt=1)


class LSTMParams(RecurrentParams):
    d_model: int = Field(72, ge=1, le=8192)


class GRUParams(RecurrentParams):
    d_model: int = Field(84, ge=1, le=8192)


class RNNParams(RecurrentParams):
    d_model: int = Field(144, ge=1, le=8192)


class TCNParams(Shared):
    d_model: int = Field(56, ge=1, le=8192)
    kernel: int = Field(3, ge=2, le=64)
    dropout: float = Field(0.0, ge=0, lt=1)


class TransformerParams(Shared):
    d_model: int = Field(56, ge=1, le=8192)
    n_heads: int = Field(4, ge=1, le=64)
    n_layers: int = Field(3, ge=1, le=64)
    d_ff: int = Field(112, ge=1, le=32768)
    dropout: float = Field(0.0, ge=0, lt=1)

    @model_validator(mode="after")
    def _consistent(self) -> TransformerParams:
        _heads_divide(self.d_model, self.n_heads, "transformer")
        return self


#: parameter schema (and defaults) per model name
PARAMS: dict[str, type[Shared]] = {
    "informer": InformerParams,
    "lstm": LSTMParams,
    "gru": GRUParams,
    "rnn": RNNParams,
    "tcn": TCNParams,
    "transformer": TransformerParams,
}
