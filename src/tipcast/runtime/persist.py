"""A fitted estimator as plain JSON data, and back: what ``Pipeline.save`` / ``Pipeline.load`` carry.

Why by hand: a pickle would do it in one line, but a pickle runs code when loaded, and a pipeline file is
something a lab copies between machines (the project refuses pickles everywhere: checkpoints load with
``weights_only``). So an estimator is written as its registry name, its constructor parameters and its
fitted attributes (the ``name_`` ones of scikit-learn's convention), encoded by type:

- numbers, strings, None, lists and dicts as JSON has them; tuples and numpy arrays tagged;
- a ``PlausibilityGate`` by its own ``to_dict``;
- a nested estimator (``combined``'s candidates) recursively;
- a neural estimator by reference: the checkpoint file (saved beside the JSON) and the backend it runs on,
  plus its own fitted attributes (mean position, gate). The trained network itself never enters the JSON.

Decoding builds each estimator with its constructor parameters, sets the fitted attributes and calls
``reset``, so a loaded estimator is fitted as the saved one was and estimates the same numbers (tested).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tipcast.estimators.base import Estimator
from tipcast.estimators.gate import PlausibilityGate
from tipcast.estimators.registry import make_estimator
from tipcast.kinematics.schema import FRAME_RATE_HZ


class PersistError(ValueError):
    """A pipeline file that cannot be read back (names the file and what is wrong)."""


def _fitted(est: Estimator) -> dict[str, Any]:
    return {k: v for k, v in vars(est).items() if k.endswith("_") and not k.startswith("_")}


def _is_neural(est: Any) -> bool:
    # a neural estimator holds its trained network as a constructor parameter (fit cannot produce it)
    return isinstance(est, Estimator) and vars(est).get("network") is not None


class Encoder:
    """Encodes values; ``neural`` collects the neural estimators met (each saved by reference)."""

    def __init__(self, model_ref: str, backend: str) -> None:
        self.model_ref, self.backend = model_ref, backend
        self.neural = 0

    def __call__(self, v: Any) -> Any:  # noqa: C901 - one branch per JSON type, flat and readable
        if v is None or isinstance(v, bool | str):
            return v
        if isinstance(v, int | float | np.integer | np.floating):
            return v.item() if isinstance(v, np.generic) else v
        if isinstance(v, np.ndarray):
            return {"__array__": v.tolist(), "dtype": str(v.dtype), "shape": list(v.shape)}
        if isinstance(v, tuple):
            return {"__tuple__": [self(x) for x in v]}
        if isinstance(v, list):
            return [self(x) for x in v]
        if isinstance(v, dict):
            if not all(isinstance(k, str) for k in v):
                raise PersistError(f"cannot save a dict with non-string keys: {list(v)[:3]}")
            return {k: self(x) for k, x in v.items()}
        if isinstance(v, PlausibilityGate):
            return {"__gate__": v.to_dict()}
        if _is_neural(v):
            self.neural += 1
            return {"__neural__": {"checkpoint": self.model_ref, "backend": self.backend,
                                   "params": self({k: x for k, x in v.get_params(deep=False).items()
                                                   if k != "network"}),
                                   "fitted": self(_fitted(v))}}
        if isinstance(v, Estimator):
            return {"__estimator__": encode_estimator(v, self)}
        raise PersistError(f"cannot save a value of type {type(v).__name__}")


def encode_estimator(est: Estimator, enc: Encoder) -> dict[str, Any]:
    """``{"name", "params", "fitted"}`` of a fitted estimator (a neural one as a reference, see module)."""
    if _is_neural(est):
        return enc(est)
    return {"name": est.name, "params": enc(est.get_params(deep=False)), "fitted": enc(_fitted(est))}


class Decoder:
    """Decodes ``Encoder``'s output; ``load_neural(checkpoint, backend)`` loads a referenced network
    (once per file: every later reference shares its model, as ``combined``'s candidate shares it)."""

    def __init__(self, base: Path, load_neural: Any) -> None:
        self.base, self.load_neural = base, load_neural
        self._networks: dict[tuple[str, str], Estimator] = {}

    def __call__(self, v: Any) -> Any:  # noqa: C901 - the tags of ``Encoder``, one branch each
        if isinstance(v, list):
            return [self(x) for x in v]
        if not isinstance(v, dict):
            return v
        if "__array__" in v:
            return np.asarray(v["__array__"], dtype=v["dtype"]).reshape(v["shape"])
        if "__tuple__" in v:
            return tuple(self(x) for x in v["__tuple__"])
        if "__gate__" in v:
            return PlausibilityGate.from_dict(v["__gate__"])
        if "__neural__" in v:
            return self._neural(v["__neural__"])
        if "__estimator__" in v:
            return decode_estimator(v["__estimator__"], self)
        return {k: self(x) for k, x in v.items()}

    def _neural(self, d: dict[str, Any]) -> Estimator:
        key = (d["checkpoint"], d["backend"])
        first = self._networks.get(key)
        if first is None:
            first = self._networks[key] = self.load_neural(self.base / d["checkpoint"], d["backend"])
        est = first.with_model(first.model, **self(d["params"]))
        _restore(est, self(d["fitted"]))
        return est


def _restore(est: Estimator, fitted: dict[str, Any]) -> None:
    est.__dict__.update(fitted)
    est.reset()


def decode_estimator(d: dict[str, Any], dec: Decoder) -> Estimator:
    """The fitted estimator ``encode_estimator`` wrote."""
    if "__neural__" in d:
        return dec(d)
    params, fitted = _in_seconds(d.get("name"), dec(d["params"]), dec(d["fitted"]))
    try:
        est = make_estimator(d["name"], **params)
    except (KeyError, TypeError) as exc:
        raise PersistError(f"estimator {d.get('name')!r}: {exc}") from None
    _restore(est, fitted)
    return est


def _in_seconds(name: str | None, params: dict[str, Any], fitted: dict[str, Any]
                ) -> tuple[dict[str, Any], dict[str, Any]]:
    """A ``combined`` saved before its times were in seconds counted K_max and the shadow spacing in
    ticks of a 30 Hz stream: the same numbers as seconds, and the fitted tick counts they imply."""
    if name != "combined" or "k_max" not in params:
        return params, fitted
    params = dict(params)
    k_max, every = int(params.pop("k_max")), int(params.pop("shadow_every", 8))
    params.update(k_max_s=k_max / FRAME_RATE_HZ, shadow_every_s=every / FRAME_RATE_HZ)
    return params, {"rate_hz_": FRAME_RATE_HZ, "k_max_": k_max, "shadow_every_": every, **fitted}


__all__ = ["Decoder", "Encoder", "PersistError", "decode_estimator", "encode_estimator"]
