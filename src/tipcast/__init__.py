"""tipcast: causal estimation of a surgical robot's tool-tip position under packet loss.

The few names a user needs, importable from here (each loads its module on first use, so ``import
tipcast`` stays cheap and never loads torch):

- ``Pipeline``, ``Tick`` and ``Packet``: the patient side as one object — packets in, estimate, error bound
  and governed command out (``tipcast.runtime.pipeline``, ``tipcast.runtime.packet``);
- ``make_estimator``, ``ESTIMATORS``: the estimators by name (``tipcast.estimators``);
- ``load_or_synthesize``, ``split_by_user``, ``Trial``: the data (a JIGSAWS folder, or the built-in synthetic
  recording) and the protocol's split by user (``tipcast.kinematics``);
- ``transmit``, ``simulate_trace``, ``CONDITIONS``: the lossy channel and the protocol's nine conditions
  (``tipcast.network``);
- ``evaluate``: score estimators on the protocol (``tipcast.benchmark.evaluate``).

Everything else is internal by convention (its module path may change).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: public name -> the module that defines it
_EXPORTS = {
    "Pipeline": "tipcast.runtime.pipeline", "Tick": "tipcast.runtime.pipeline",
    "Packet": "tipcast.runtime.packet",
    "make_estimator": "tipcast.estimators", "ESTIMATORS": "tipcast.estimators",
    "load_or_synthesize": "tipcast.kinematics", "split_by_user": "tipcast.kinematics",
    "Trial": "tipcast.kinematics",
    "transmit": "tipcast.network", "simulate_trace": "tipcast.network", "CONDITIONS": "tipcast.network",
    "evaluate": "tipcast.benchmark.evaluate",
}
__all__ = ["CONDITIONS", "ESTIMATORS", "Packet", "Pipeline", "Tick", "Trial", "evaluate",
           "load_or_synthesize", "make_estimator", "simulate_trace", "split_by_user", "transmit"]

if TYPE_CHECKING:
    from tipcast.benchmark.evaluate import evaluate
    from tipcast.estimators import ESTIMATORS, make_estimator
    from tipcast.kinematics import Trial, load_or_synthesize, split_by_user
    from tipcast.network import CONDITIONS, simulate_trace, transmit
    from tipcast.runtime.packet import Packet
    from tipcast.runtime.pipeline import Pipeline, Tick


def __getattr__(name: str) -> Any:
    # PEP 562: load the defining module on first access (``from tipcast import Pipeline`` included)
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'tipcast' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
