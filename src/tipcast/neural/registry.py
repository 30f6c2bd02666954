"""The neural models by name and their default parameters: plain data, no torch (a report or a CLI listing
the models must not pay for importing it). ``tipcast.neural.models.build_model`` builds them.

Default sizes give every model a similar parameter count (see ``tipcast train --help`` / BENCHMARKS.md).
Every model also gets the same closed-form linear stage under it (``linear_ticks``, see
``tipcast.training.linear_stage``; 0 = none): same inputs, same budget, same starting point.
"""

from __future__ import annotations

from typing import Any

MODEL_NAMES = ("informer", "lstm", "gru", "rnn", "tcn", "transformer")

#: defaults per model, chosen for roughly equal parameter counts (75-90 k at c_in = 18, the Informer ~79 k)
DEFAULTS: dict[str, dict[str, Any]] = {
    "informer": {"d_model": 48, "n_heads": 4, "e_layers": 2, "d_layers": 1, "d_ff": 96, "dropout": 0.0,
                 "attention": "prob", "factor": 5, "distil": True},
    "lstm": {"d_model": 72, "n_layers": 2},
    "gru": {"d_model": 84, "n_layers": 2},
    "rnn": {"d_model": 144, "n_layers": 2},
    "tcn": {"d_model": 56},
    "transformer": {"d_model": 56, "n_heads": 4, "n_layers": 3, "d_ff": 112},
}
#: defaults every model shares: ticks the linear stage sees (checkpoints without the key: 0, no stage)
SHARED_DEFAULTS: dict[str, Any] = {"linear_ticks": 16}


def model_params(name: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    if name not in MODEL_NAMES:
        raise ValueError(f"unknown model {name!r}; expected one of {MODEL_NAMES}")
    return {**SHARED_DEFAULTS, **DEFAULTS[name], **(overrides or {})}
