"""The 76-column JIGSAWS kinematics schema: the one place that knows column numbers.

Columns (0-indexed here; the JIGSAWS readme counts from 1): four blocks of 19 values, in the order
left master (MTM), right master, left patient-side manipulator (PSM), right PSM. Within a block:
tool-tip position xyz (3), rotation matrix (9), linear velocity xyz (3), angular velocity xyz (3),
gripper angle (1). Positions are in metres, velocities in m/s (linear) and rad/s (angular).

Everything else in the package addresses columns through the names below.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_COLUMNS = 76
BLOCK = 19
#: JIGSAWS' kinematics rate; any other recording carries its own (``Trial.rate_hz``) and every duration in
#: the package is in seconds, turned into ticks at the stream's rate by ``ticks`` / ``ticks_at``
FRAME_RATE_HZ = 30.0
DT = 1.0 / FRAME_RATE_HZ

ARMS = ("master_left", "master_right", "psm_left", "psm_right")
# Offsets of the fields within one 19-column block: name -> (start, stop).
FIELDS: dict[str, tuple[int, int]] = {
    "position": (0, 3),
    "rotation": (3, 12),
    "linear_velocity": (12, 15),
    "angular_velocity": (15, 18),
    "gripper": (18, 19),
}

#: Largest physically possible |value| of each field, for rejecting corrupt input (not a tuning knob).
#: The real JIGSAWS data stay far inside (Knot_Tying / Needle_Passing maxima: position 0.48 m, rotation
#: 1.00002, linear velocity 0.34 m/s, angular velocity 12.6 rad/s, gripper 1.93 rad).
PHYSICAL_BOUNDS: dict[str, tuple[float, str]] = {
    "position": (10.0, "m"),               # no surgical workspace is 10 m from the robot's origin
    "rotation": (1.5, ""),                 # rotation-matrix entries lie in [-1, 1]; margin for rounding
    "linear_velocity": (100.0, "m/s"),     # a tool tip moving faster than this is a corrupt value
    "angular_velocity": (1000.0, "rad/s"),  # ~160 turns per second
    "gripper": (6.3, "rad"),               # a gripper cannot open more than a full turn (2 pi)
}


def field(arm: str, name: str) -> slice:
    """Columns of one field of one arm, e.g. ``field("psm_left", "position")`` -> slice(38, 41)."""
    if arm not in ARMS:
        raise KeyError(f"unknown arm {arm!r}; expected one of {ARMS}")
    if name not in FIELDS:
        raise KeyError(f"unknown field {name!r}; expected one of {tuple(FIELDS)}")
    base = ARMS.index(arm) * BLOCK
    start, stop = FIELDS[name]
    return slice(base + start, base + stop)


def ticks(seconds: float, rate_hz: float = FRAME_RATE_HZ, minimum: int = 0) -> int:
    """The whole number of ticks nearest ``seconds`` at ``rate_hz`` (at least ``minimum``): the one place a
    duration becomes a tick count. A duration written as n ticks of 1/30 s gives back exactly n at 30 Hz
    (``round`` absorbs the rounding of n / 30 · 30), so JIGSAWS' numbers do not move."""
    if not rate_hz > 0:
        raise ValueError(f"ticks: the rate must be > 0 Hz, got {rate_hz}")
    return max(int(minimum), int(round(float(seconds) * float(rate_hz))))


def ticks_at(n_30hz: float, rate_hz: float = FRAME_RATE_HZ, minimum: int = 0) -> int:
    """A duration chosen as ``n_30hz`` JIGSAWS ticks (1/30 s each), in ticks at ``rate_hz``: the same
    seconds (``ticks`` of n / 30 s)."""
    return ticks(n_30hz / FRAME_RATE_HZ, rate_hz, minimum)


def _columns(pairs: list[tuple[str, str]]) -> np.ndarray:
    return np.concatenate([np.arange(N_COLUMNS)[field(a, f)] for a, f in pairs])


@dataclass(frozen=True)
class Schema:
    """Named column groups used across the package (index arrays into a T x 76 frame array)."""

    #: the estimation target: both PSM tool-tip positions, [left xyz, right xyz] (6 columns)
    psm_position: np.ndarray
    #: both PSM linear velocities in the same order as ``psm_position`` (6 columns)
    psm_velocity: np.ndarray
    #: both master tool-tip positions (6 columns)
    master_position: np.ndarray
    master_velocity: np.ndarray


SCHEMA = Schema(
    psm_position=_columns([("psm_left", "position"), ("psm_right", "position")]),
    psm_velocity=_columns([("psm_left", "linear_velocity"), ("psm_right", "linear_velocity")]),
    master_position=_columns([("master_left", "position"), ("master_right", "position")]),
    master_velocity=_columns([("master_left", "linear_velocity"), ("master_right", "linear_velocity")]),
)

#: Human-readable names of the 6 target values, in the order of ``SCHEMA.psm_position``.
TARGET_NAMES = ("psm_left_x", "psm_left_y", "psm_left_z", "psm_right_x", "psm_right_y", "psm_right_z")


def column_bounds() -> np.ndarray:
    """The 76 per-column bounds of ``PHYSICAL_BOUNDS`` (|value| above its bound is not physical)."""
    bounds = np.empty(N_COLUMNS)
    for arm in ARMS:
        for name, (bound, _unit) in PHYSICAL_BOUNDS.items():
            bounds[field(arm, name)] = bound
    return bounds


def column_names() -> list[str]:
    """All 76 column names, e.g. ``psm_left.position.x`` or ``master_right.rotation.r12``."""
    names: list[str] = []
    for arm in ARMS:
        for name, (start, stop) in FIELDS.items():
            width = stop - start
            if width == 3:
                names += [f"{arm}.{name}.{c}" for c in "xyz"]
            elif width == 9:
                names += [f"{arm}.{name}.r{i}{j}" for i in range(1, 4) for j in range(1, 4)]
            else:
                names.append(f"{arm}.{name}")
    return names
