"""Synthetic JIGSAWS-shaped trials: the built-in data set used when no dataset path is given.

Each arm's tool tip moves through a random sequence of knot-tying-like segments, all starting and ending
at rest so the path is smooth (continuous velocity and acceleration):

- *reach*: a minimum-jerk move to a new way-point in the arm's workspace;
- *loop*: a wrap, one or two turns of a circle in a random plane through the current point, with a
  minimum-jerk phase profile and a wrist twist about the loop axis;
- *pause*: the tool is held still; positions and rotations are bit-identical frame to frame (the real
  PSM data has such frozen stretches, about 5 % of frames).

A small smooth wobble (1.5-4 Hz, ~0.15 mm) is added inside moving segments only. The gripper opens and
closes at random times (minimum-jerk transitions). Rotations are ``exp(theta(t)) @ R0`` with a smooth
rotation-vector path ``theta`` that moves with the segments, so they are valid and smoothly varying.

Master / PSM coupling (fixed, documented, tested):
    ``psm_position[t] = offset + motion_scale * master_position[t - lag]``  (index clipped at 0)
    ``psm_rotation[t] = R_align @ master_rotation[t - lag]``
    ``psm_gripper[t]  = grip_scale * master_gripper[t - lag]``
with ``motion_scale = 0.5``: on the real knot-tying data the ratio of PSM to master step sizes is
0.41-0.61 per axis and the speed percentiles differ by ~0.5 (experiments/data_facts).

Velocity columns: linear velocity is the central difference of position (m/s, ``np.gradient`` at 30 Hz)
plus a little sensor noise while moving; angular velocity is the central difference of the rotation,
``log(R[t+1] R[t-1]^T) / (2 dt)`` in the base frame (rad/s). Values are rounded to 1e-6, as in the files.

Trials are named ``Synthetic_<U><NNN>`` (task "Synthetic"), users B, C, ..., so splits work unchanged.
Each trial is drawn from ``default_rng([seed, user_index, repetition])``: deterministic and independent of
how many other trials are requested.
"""

from __future__ import annotations

import string
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from tipcast.kinematics.schema import DT, FRAME_RATE_HZ, N_COLUMNS, field
from tipcast.kinematics.trial import Trial

SIDES = ("left", "right")
TASK = "Synthetic"


@dataclass(frozen=True)
class SyntheticConfig:
    """Generator parameters; defaults put the data-facts numbers in the range of real knot tying."""

    min_frames: int = 1000
    max_frames: int = 2500
    motion_scale: float = 0.5  # PSM displacement / master displacement
    lag_frames: int = 1  # PSM follows the master this many frames late
    grip_scale: float = 0.6  # PSM gripper angle / master gripper angle (real std ratio ~0.6)
    # PSM workspace: way-points ~ centre + N(0, workspace_std) per axis (real PSM position std 1.1-1.4 cm)
    workspace_std_m: float = 0.013
    psm_centre_m: tuple[tuple[float, float, float], ...] = ((0.044, 0.045, -0.007), (0.079, 0.037, -0.054))
    master_centre_m: tuple[tuple[float, float, float], ...] = ((0.125, 0.011, 0.366), (-0.133, 0.028, 0.346))
    # segment mix and durations (seconds, before the per-user tempo factor)
    p_reach: float = 0.50
    p_loop: float = 0.38
    p_pause: float = 0.12
    reach_s: tuple[float, float] = (1.0, 3.2)
    loop_s: tuple[float, float] = (2.5, 5.5)
    loop_radius_m: tuple[float, float] = (0.003, 0.008)
    loop_turns: tuple[float, float] = (1.0, 2.0)
    pause_s: tuple[float, float] = (0.3, 2.0)
    wobble_m: float = 0.00015
    velocity_noise: float = 0.25  # sensor noise std as a fraction of the trial's per-axis velocity std
    orientation_std_rad: float = 0.3
    twist_per_turn_rad: float = 0.6
    grip_closed: float = -1.7  # master gripper angle, rad (real master range ~[-1.9, 0.5])
    grip_open: float = 0.5
    grip_interval_s: float = 3.0  # mean time between gripper events
    grip_transition_s: float = 0.4


def _min_jerk(n: int) -> np.ndarray:
    """Minimum-jerk profile sampled at the n frames after the start; ends exactly at 1."""
    tau = np.arange(1, n + 1) / n
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _tip_path(rng: np.random.Generator, n: int, centre: np.ndarray, cfg: SyntheticConfig,
              tempo: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One arm's tool-tip path in PSM space: positions (n,3), rotation vectors (n,3), moving mask (n,)."""
    pos, rot, moving = np.empty((n, 3)), np.empty((n, 3)), np.zeros(n, bool)
    p = centre + rng.normal(0, cfg.workspace_std_m, 3)
    theta = rng.normal(0, cfg.orientation_std_rad, 3)
    pos[0], rot[0] = p, theta
    t = 1
    kinds = ("reach", "loop", "pause")
    probs = np.array([cfg.p_reach, cfg.p_loop, cfg.p_pause])
    while t < n:
        kind = kinds[rng.choice(3, p=probs / probs.sum())]
        lo, hi = {"reach": cfg.reach_s, "loop": cfg.loop_s, "pause": cfg.pause_s}[kind]
        k = max(2, round(rng.uniform(lo, hi) * tempo * FRAME_RATE_HZ))
        if k > n - t:  # no room to finish a movement (a cut one would end mid-flight): hold to the end
            kind, k = "pause", n - t
        s = _min_jerk(k)[:, None]
        if kind == "pause":
            seg_p, seg_r = np.repeat(p[None], k, 0), np.repeat(theta[None], k, 0)
        else:
            if kind == "reach":
                target = centre + np.clip(rng.normal(0, cfg.workspace_std_m, 3), -2.5 * cfg.workspace_std_m,
                                          2.5 * cfg.workspace_std_m)
                seg_p = p + s * (target - p)
                theta_target = rng.normal(0, cfg.orientation_std_rad, 3)
            else:  # loop: circle through p in the plane normal to axis, phase phi0 -> phi0 + 2 pi turns
                axis = _unit(rng.normal(size=3))
                u = _unit(np.cross(axis, rng.normal(size=3)))
                v = np.cross(axis, u)
                r, turns = rng.uniform(*cfg.loop_radius_m), rng.uniform(*cfg.loop_turns)
                phi0 = rng.uniform(0, 2 * np.pi)
                phi = phi0 + 2 * np.pi * turns * s
                c = p - r * (np.cos(phi0) * u + np.sin(phi0) * v)
                seg_p = c + r * (np.cos(phi) * u + np.sin(phi) * v)
                theta_target = theta + cfg.twist_per_turn_rad * turns * axis
            # wobble: a few slow sinusoids under a window that is 0 at both ends (pauses stay frozen)
            tt = np.arange(k) * DT
            freqs = rng.uniform(1.5, 4.0, (3, 1))
            wobble = np.sin(2 * np.pi * freqs * tt + rng.uniform(0, 2 * np.pi, (3, 1))).T
            window = np.sin(np.pi * np.arange(1, k + 1) / k)[:, None] ** 2
            seg_p = seg_p + cfg.wobble_m * window * wobble
            seg_r = theta + s * (theta_target - theta)
            moving[t:t + k] = True
        pos[t:t + k], rot[t:t + k] = seg_p, seg_r
        p, theta = seg_p[-1].copy(), seg_r[-1].copy()
        t += k
    return pos, rot, moving


def _gripper(rng: np.random.Generator, n: int, cfg: SyntheticConfig) -> np.ndarray:
    """Master gripper angle: open/close events at random times, minimum-jerk transitions."""
    g = np.empty(n)
    level = cfg.grip_closed
    g[:] = level
    t = int(rng.exponential(cfg.grip_interval_s) * FRAME_RATE_HZ)
    k = max(2, round(cfg.grip_transition_s * FRAME_RATE_HZ))
    closed = True
    while t < n:
        base = cfg.grip_open if closed else cfg.grip_closed
        target = base + rng.normal(0, 0.1)
        m = min(k, n - t)
        g[t:t + m] = level + _min_jerk(k)[:m] * (target - level)
        g[t + m:] = target
        level, closed = target, not closed
        t += m + 1 + int(rng.exponential(cfg.grip_interval_s) * FRAME_RATE_HZ)
    return g


def _angular_velocity(R: Rotation) -> np.ndarray:
    """Base-frame angular velocity (rad/s) of a rotation sequence by central differences."""
    n = len(R)
    nxt = np.minimum(np.arange(n) + 1, n - 1)
    prv = np.maximum(np.arange(n) - 1, 0)
    span = (nxt - prv) * DT
    return (R[nxt] * R[prv].inv()).as_rotvec() / span[:, None]


def _lagged(x: np.ndarray, lag: int) -> np.ndarray:
    return x if lag == 0 else np.concatenate([np.repeat(x[:1], lag, 0), x[:-lag]])


def _linear_velocity(rng: np.random.Generator, pos: np.ndarray, moving: np.ndarray,
                     cfg: SyntheticConfig) -> np.ndarray:
    vel = np.gradient(pos, DT, axis=0)
    noise = rng.normal(0, 1, vel.shape) * cfg.velocity_noise * vel.std(0)
    return vel + noise * moving[:, None]


def synthetic_trial(name: str, user: str, rng: np.random.Generator, cfg: SyntheticConfig,
                    tempo: float = 1.0) -> Trial:
    """One synthetic trial (all 76 columns) drawn from ``rng``."""
    n = int(rng.integers(cfg.min_frames, cfg.max_frames + 1))
    frames = np.zeros((n, N_COLUMNS))
    s, lag = cfg.motion_scale, cfg.lag_frames
    for i, side in enumerate(SIDES):
        psm_centre, master_centre = np.array(cfg.psm_centre_m[i]), np.array(cfg.master_centre_m[i])
        q, theta, moving = _tip_path(rng, n, psm_centre, cfg, tempo)
        # master drives; PSM = offset + s * master, one lag later
        master_pos = master_centre + (q - psm_centre) / s
        offset = psm_centre - s * master_centre
        psm_pos = offset + s * _lagged(master_pos, lag)
        R0 = Rotation.random(random_state=rng)
        R_align = Rotation.random(random_state=rng)
        master_R = Rotation.from_rotvec(theta) * R0
        psm_R = R_align * Rotation.from_matrix(_lagged(master_R.as_matrix(), lag))
        master_grip = _gripper(rng, n, cfg)
        for arm, pos, R, grip, mov in (
            (f"master_{side}", master_pos, master_R, master_grip, moving),
            (f"psm_{side}", psm_pos, psm_R, cfg.grip_scale * _lagged(master_grip, lag), _lagged(moving, lag)),
        ):
            frames[:, field(arm, "position")] = pos
            frames[:, field(arm, "rotation")] = R.as_matrix().reshape(n, 9)
            frames[:, field(arm, "linear_velocity")] = _linear_velocity(rng, pos, mov, cfg)
            frames[:, field(arm, "angular_velocity")] = _angular_velocity(R)
            frames[:, field(arm, "gripper")] = grip[:, None]
    frames = np.round(frames, 6)  # the release's files carry 6 decimals
    return Trial(name=name, task=TASK, user=user, frames=frames, skill="", grs=None)


def synthetic_task(seed: int = 0, n_users: int = 8, trials_per_user: int = 4,
                   config: SyntheticConfig | None = None) -> list[Trial]:
    """JIGSAWS-shaped synthetic trials for users B, C, ... (8 users: B..I, as in JIGSAWS), sorted by name.

    Each user has a tempo (segment durations x 0.75-1.3), so users differ as surgeons do.
    """
    cfg = config or SyntheticConfig()
    letters = string.ascii_uppercase[1:]  # JIGSAWS users start at B
    if not 1 <= n_users <= len(letters):
        raise ValueError(f"n_users must be in 1..{len(letters)}, got {n_users}")
    if trials_per_user < 1:
        raise ValueError(f"trials_per_user must be >= 1, got {trials_per_user}")
    trials = []
    for ui, user in enumerate(letters[:n_users]):
        tempo = float(np.random.default_rng([seed, ui]).uniform(0.75, 1.3))
        for rep in range(1, trials_per_user + 1):
            rng = np.random.default_rng([seed, ui, rep])
            trials.append(synthetic_trial(f"{TASK}_{user}{rep:03d}", user, rng, cfg, tempo))
    return trials
