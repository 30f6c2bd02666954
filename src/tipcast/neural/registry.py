"""The neural models by name and their parameters: plain data, no torch (a report or a CLI listing the
models must not pay for importing it). ``tipcast.neural.models.build_model`` builds them.

The parameter schemas and their defaults live in ``tipcast.models.params`` (one place, validated);
every model also gets the same closed-form linear stage under it (``linear_ticks``, see
``tipcast.training.linear_stage``; 0 = none): same inputs, same budget, same starting point.
"""

from __future__ import annotations

from typing import Any

from tipcast.models.params import PARAMS, validated

MODEL_NAMES = tuple(PARAMS)


def model_params(name: str, overrides: dict[str, Any] | None = None, source: str = "model_params"
                 ) -> dict[str, Any]:
    """Every constructor parameter of model ``name``: the defaults with ``overrides`` applied, validated
    (unknown keys and out-of-range values raise a one-line ``ValueError`` naming ``source``)."""
    if name not in PARAMS:
        raise ValueError(f"unknown model {name!r}; expected one of {MODEL_NAMES}")
    return validated(PARAMS[name], dict(overrides or {}), f"{source} ({name})").to_dict()

