"""How much of the PSM's motion after a packet is linearly predictable from that packet and the few before it.

A least-squares model on the last N ticks' 1-step position differences (PSM; optionally master) and
velocities predicts p_{s+k} − p_s, fitted on the training users, scored on validation user C and on the
test users, and printed as the RMSE ratio to velocity extrapolation with a least-squares gain. All ticks
are anchors (no loss channel): this measures the signal in the data, not an estimator. ``--long`` instead
asks the same of long horizons (k = 8 … 128): a least-squares model on PSM and master displacements over
lags 1 … 96 plus both velocities, against damped velocity (τ = 8.76 frames, least-squares gain). Usage:

    python -m experiments linear_ceiling --data ../shared/data/jigsaws
    python -m experiments linear_ceiling --data ../shared/data/jigsaws --long
    python -m experiments linear_ceiling --tiny      # both tables on synthetic data (seconds; the test suite)
"""

from __future__ import annotations

import argparse

import numpy as np

from tipcast.kinematics import SCHEMA, Trial, load_task, split_by_user, synthetic_task


def design(trials, n_lags: int, k: int, master: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    X, Y, V = [], [], []
    for t in trials:
        F = t.frames
        P, vel = F[:, SCHEMA.psm_position], F[:, SCHEMA.psm_velocity] / 30.0
        s = np.arange(n_lags + 1, len(P) - k)
        cols = [np.concatenate([P[s - i] - P[s - i - 1] for i in range(n_lags)], 1), vel[s]]
        if master:
            M, MV = F[:, SCHEMA.master_position], F[:, SCHEMA.master_velocity] / 30.0
            cols += [np.concatenate([MV[s - i] for i in range(n_lags)], 1),
                     np.concatenate([M[s - i] - M[s - i - 1] for i in range(n_lags)], 1)]
        X.append(np.concatenate(cols + [np.ones((len(s), 1))], 1))
        Y.append(P[s + k] - P[s])
        V.append(vel[s])
    return np.concatenate(X), np.concatenate(Y), np.concatenate(V)


LONG_LAGS = (1, 2, 4, 8, 16, 32, 64, 96)
TAU = 8.76  # frames: the damped-velocity estimator's fitted τ on the training users


def design_long(trials, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Displacements over LONG_LAGS (PSM, master) + velocities; target p_{s+k} - p_s; damped basis."""
    X, Y, B = [], [], []
    for t in trials:
        F = t.frames
        P, V = F[:, SCHEMA.psm_position], F[:, SCHEMA.psm_velocity] / 30.0
        M, MV = F[:, SCHEMA.master_position], F[:, SCHEMA.master_velocity] / 30.0
        s = np.arange(max(LONG_LAGS), len(P) - k)
        cols = [P[s] - P[s - j] for j in LONG_LAGS] + [M[s] - M[s - j] for j in LONG_LAGS]
        X.append(np.concatenate(cols + [V[s], MV[s], np.ones((len(s), 1))], 1))
        Y.append(P[s + k] - P[s])
        B.append(V[s] * TAU * -np.expm1(-k / TAU))
    return np.concatenate(X), np.concatenate(Y), np.concatenate(B)


def main_long(split, rmse, horizons=(8, 16, 32, 48, 64, 96, 128)) -> None:
    print("| k | damped velocity, val C (mm) | ridge, val C (mm) | val ratio | test E,I ratio |")
    print("|---|---|---|---|---|")
    for k in horizons:
        X, Y, B = design_long(split.train, k)
        g = float((B * Y).sum() / (B * B).sum())
        A = X.T @ X
        w = np.linalg.solve(A + 1e-6 * np.trace(A) / len(A) * np.eye(len(A)), X.T @ Y)
        row = []
        for users in (split.val, split.test):
            Xe, Ye, Be = design_long(users, k)
            row.append((rmse(Ye - g * Be), rmse(Ye - Xe @ w)))
        (dv, rv), (dt, rt) = row
        print(f"| {k} | {1e3 * dv:.3f} | {1e3 * rv:.3f} | {rv / dv:.3f} | {rt / dt:.3f} |")


def tiny_trials(frames: int = 400) -> list[Trial]:
    """One short synthetic trial per user B..I (every split non-empty)."""
    return [Trial(name=t.name, task=t.task, user=t.user, frames=t.frames[:frames].copy())
            for t in synthetic_task(seed=0, n_users=8, trials_per_user=1)]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--task", default="Knot_Tying")
    ap.add_argument("--lags", type=int, default=4)
    ap.add_argument("--long", action="store_true", help="long horizons with long-lag displacements")
    ap.add_argument("--tiny", action="store_true", help="synthetic data, both tables (seconds)")
    args = ap.parse_args(argv)
    split = split_by_user(tiny_trials() if args.tiny else load_task(args.data, args.task))
    rmse = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    if args.long or args.tiny:
        main_long(split, rmse, (8, 32) if args.tiny else (8, 16, 32, 48, 64, 96, 128))
        if not args.tiny:
            return
    print("| k | inputs | val C ratio | test E,I ratio |\n|---|---|---|---|")
    for k in (1, 2, 4, 8, 16):
        for master in (False, True):
            X, Y, V = design(split.train, args.lags, k, master)
            w = np.linalg.lstsq(X, Y, rcond=None)[0]
            g = float((V * Y).sum() / (V * V).sum())
            ratios = []
            for users in (split.val, split.test):
                Xe, Ye, Ve = design(users, args.lags, k, master)
                ratios.append(rmse(Ye - Xe @ w) / rmse(Ye - g * Ve))
            name = "PSM + master" if master else "PSM only"
            print(f"| {k} | {name} | {ratios[0]:.3f} | {ratios[1]:.3f} |")


if __name__ == "__main__":
    main()
