"""Safe output: a calibrated error bound on every estimate, and a governor on the command sent to the robot.

- ``bounds``: Mondrian, normalised split-conformal radius per arm and tick, with an online (ACI) update;
  ``conformal``: its calibration on the validation user's streams; ``offline``: the radius of a whole stream.
- ``shadow``: shadow forecasts (the reference's, and ``peek_lost`` for an estimator's own) — the free,
  causal difficulty signal the bound is normalised by and adapts on.
- ``governor``: tracking / predicting / holding / rejoining, never breaking step, speed, acceleration or box.
- ``evaluate``: the offline metrics of PROTOCOL.md v2 (coverage, radius, oracle; governor metrics).
"""

from tipcast.safety.bounds import BoundConfig, ConformalBound, conformal_quantile
from tipcast.safety.conformal import calibrate
from tipcast.safety.governor import STATES, Governor, Limits, count_violations
from tipcast.safety.offline import bound_stream
from tipcast.safety.shadow import ShadowReference, peek_lost

__all__ = ["STATES", "BoundConfig", "ConformalBound", "Governor", "Limits", "ShadowReference", "bound_stream",
           "calibrate", "conformal_quantile", "count_violations", "peek_lost"]
