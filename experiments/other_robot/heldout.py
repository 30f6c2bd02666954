"""Why is `combined` (six classical candidates) above 1.00x the best classical on the other-robot stand-in at
250 Hz, and does a variant fix it? Scored on a *training* user held out of training (H by default), never on
the test users: the weights are fitted on validation user C as `evaluate` does, so H is as new to them as a
test user is.

Variants (comma-separated, parts joined by "+"): ``base`` (shipped), ``train`` (``start="training"``: Hedge's
starting losses from the training users, η and γ then chosen on C), ``union`` (the combination's bins are
the union of the bins in seconds and JIGSAWS' bins in ticks: k = 1..5 ticks alone at any rate; patched here,
as ``experiments/rates/variants.py`` does), ``ls=X`` (``loss_scale=X``: Hedge's losses clipped at X times
the median candidate's RMS shadow error instead of 2), ``tune`` (η and γ chosen on C's streams and as many
training streams, not on C's alone), ``eta>=X`` (η from the grid's values >= X per 1/30 s only), ``timed``
(each bin's losses decayed per tick since its last update, not per update: ``timed_means``, a prototype of
the batch path only).

``--diagnose COND``: for the first of ``--variants`` on COND, per bin of k, the real lost ticks' RMSE per
candidate beside the shadow samples' (what the weights learn from) and the combination's.

Usage (DS: ``run.py``'s stand-in, imported as a user would)::

    PYTHONPATH=src python experiments/other_robot/heldout.py --write-stand-in RAW
    tipcast import RAW --files '{user}_{rep}_{arm}' --time 2 --position 3,4,5 --unit um [--rate 100] --out DS
    PYTHONPATH=src python experiments/other_robot/heldout.py DS --variants base,train,union
    PYTHONPATH=src python experiments/other_robot/heldout.py DS --diagnose c1 [--variants union]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from tipcast.benchmark.evaluate import fit_estimator
from tipcast.estimators import combined as cmod
from tipcast.estimators import hedge
from tipcast.estimators.combined import CombinedEstimator
from tipcast.kinematics.sources import load_sources, split_sources
from tipcast.kinematics.splits import Split
from tipcast.network.stream import frames_since_received
from tipcast.protocol.streams import fit_streams, make_streams

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "rates"))
from variants import union_bins  # noqa: E402

CLASSICAL = ("hold-last", "linear", "velocity", "damped-velocity", "kalman-cv", "kalman-ca")
SECONDS_BINS, MEANS = hedge.combination_bins, hedge.discounted_means


class TunedOnMore(CombinedEstimator):
    """η and γ chosen on the weight streams and as many training streams (not on C alone)."""

    def _fit(self, streams: list) -> dict:
        est, orig, seen = self, hedge.fit_hedge, {}
        own_pieces = self._pieces

        def remember(f: dict, stream: object) -> dict:
            seen["f"] = f
            return own_pieces(f, stream)

        def fit_hedge(pieces: list, *args: object, **kw: object) -> dict:
            extra = [own_pieces(seen["f"], s) for s in streams[::max(1, len(streams) // len(pieces))]]
            return orig(pieces + extra, *args, **kw)

        est._pieces, hedge.fit_hedge = remember, fit_hedge
        try:
            return super()._fit(streams)
        finally:
            hedge.fit_hedge = orig
            del est._pieces


def timed_means(p: dict, values: np.ndarray, init: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``hedge.discounted_means`` with each bin's state decayed by γ per *tick* since its last update (not
    per update): a memory of the same stretch of time for every bin. The start is the steady state of the
    bin's update rate on this stream (a prototype: the batch path only, that rate read off the whole
    stream — it depends on the anchors and the losses, not on the motion)."""
    T, nb, D = int(p["T"]), *init.shape
    sums = np.zeros((T, nb, D))
    np.add.at(sums, (p["t"], p["bin"]), values)
    cnt = np.zeros((T, nb))
    np.add.at(cnt, (p["t"], p["bin"]), 1.0)
    scored = cnt > 0
    start = cur = init * (scored.mean(axis=0) / (1.0 - g))[:, None]
    last = np.zeros(nb)
    S = np.empty((T, nb, D))
    for t in np.flatnonzero(scored.any(axis=1)):
        has = scored[t]
        cur = cur.copy()
        cur[has] = (g[has] ** (t - last[has]))[:, None] * cur[has] + sums[t, has] / cnt[t, has, None]
        last[has] = t
        S[t] = cur
    # fill the ticks between updates with the last state
    filled = scored.any(axis=1)
    idx = np.where(filled, np.arange(T), 0)
    np.maximum.accumulate(idx, out=idx)
    out = S[idx]
    out[:np.argmax(filled) if filled.any() else T] = start  # before the first update
    return out


def _sharp(base: type, lowest: float) -> type:
    """``base`` with η chosen from the grid's values >= ``lowest`` only (weights that can follow a user)."""

    class Sharp(base):  # type: ignore[misc, valid-type]
        def _fit(self, streams: list) -> dict:
            grid = cmod.ETA_GRID
            cmod.ETA_GRID = tuple(e for e in grid if e >= lowest)
            try:
                return super()._fit(streams)
            finally:
                cmod.ETA_GRID = grid
    return Sharp


def make(variant: str) -> CombinedEstimator:
    kw: dict = {"classical": CLASSICAL}
    cls = CombinedEstimator
    for part in variant.split("+"):
        if part == "train":
            kw["start"] = "training"
        elif part == "tune":
            cls = TunedOnMore
        elif part.startswith("ls="):
            kw["loss_scale"] = float(part[3:])
        elif part == "timed":
            pass  # hedge.discounted_means patched around fit and scoring (main)
        elif part.startswith("eta>="):  # the grid's η from this value up (per 1/30 s)
            cls = _sharp(cls, float(part[5:]))
        elif part not in ("base", "union"):
            raise SystemExit(f"unknown variant part {part!r}")
    return cls(**kw)


def lost_rmse(streams: list, outs: list[dict], name: str) -> float:
    err = np.concatenate([(o[name] - s.truth)[frames_since_received(s.received) >= 1]
                          for s, o in zip(streams, outs, strict=True)])
    return float(np.sqrt((err**2).mean()))


def diagnose(ce: CombinedEstimator, streams: list) -> None:
    nb, J = len(ce.bins_), len(ce.names_)
    real, rn, sh, sn, comb = np.zeros((nb, J)), np.zeros(nb), np.zeros((nb, J)), np.zeros(nb), np.zeros(nb)
    for s in streams:
        p = ce._pieces(ce.__dict__, s)
        np.add.at(real, p["bin_lost"], ((p["outs"] - p["truth"][:, None]) ** 2).sum(-1))
        np.add.at(rn, p["bin_lost"], 1)
        np.add.at(sh, p["bin"], p["e2"])
        np.add.at(sn, p["bin"], 1)
        np.add.at(comb, p["bin_lost"], ((ce._combine_lost(p) - p["truth"]) ** 2).sum(-1))
    print("| bin (ticks) | real lost ticks | " + " | ".join(f"real {n}" for n in ce.names_)
          + " | real combined | " + " | ".join(f"shadow {n}" for n in ce.names_) + " |")
    for b, (lo, hi) in enumerate(ce.bins_):
        r = np.sqrt(real[b] / max(rn[b], 1)) * 1e3
        s = np.sqrt(sh[b] / max(sn[b], 1)) * 1e3
        print(f"| {lo}-{hi} | {int(rn[b])} | " + " | ".join(f"{x:.4f}" for x in r)
              + f" | {np.sqrt(comb[b] / max(rn[b], 1)) * 1e3:.4f} | "
              + " | ".join(f"{x:.4f}" for x in s) + " |")
    print("(RMSE in mm; the shadow columns are what the weights are learned from, binned by k the same way)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", nargs="?", help="an imported dataset (tipcast import)")
    ap.add_argument("--write-stand-in", metavar="RAW", type=Path, default=None,
                    help="write run.py's stand-in files (from ../shared/data/jigsaws) to RAW and stop")
    ap.add_argument("--variants", default="base,train,union")
    ap.add_argument("--conditions", default="c1,c2,c3,c4,c5,c6")
    ap.add_argument("--traces", type=int, default=1)
    ap.add_argument("--held-out", default="H", help="a training user, scored (never a test user)")
    ap.add_argument("--diagnose", metavar="COND", default=None)
    ap.add_argument("--tiny", action="store_true", help="the built-in synthetic trials, c3, base and union")
    a = ap.parse_args()
    if a.tiny:
        a.variants, a.conditions, a.traces = "base,union", "c3", 1
    if a.write_stand_in is not None:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from run import HERE, write_arm_files
        print(write_arm_files(a.write_stand_in, data=(HERE.parents[1] / "../shared/data/jigsaws").resolve()),
              "trials written to", a.write_stand_in)
        return
    if a.data is None and not a.tiny:
        ap.error("give DS (or --write-stand-in RAW, or --tiny)")
    with threadpool_limits(1):
        split = split_sources(load_sources([] if a.tiny else [a.data], tasks=("Knot_Tying",)))
        held = [t for t in split.train if t.user == a.held_out]
        if not held:
            raise SystemExit(f"{a.held_out} is not a training user of {a.data}")
        rest = [t for t in split.train if t.user != a.held_out]
        split = Split(rest, split.val, split.test, users=split.users)
        fit = fit_streams(split.train)
        conds = [a.diagnose] if a.diagnose else a.conditions.split(",")
        scored = [make_streams(held, c, range(100, 100 + a.traces)) for c in conds]
        print(f"{a.data or 'synthetic'}: {held[0].rate_hz:g} Hz, weights on {','.join(split.users.val)}, "
              f"scored on {a.held_out} ({sum(len(t.frames) for t in held)} ticks), K={a.traces}")
        if a.diagnose:  # the first variant's
            v = a.variants.split(",")[0]
            hedge.combination_bins = union_bins if "union" in v.split("+") else SECONDS_BINS
            try:
                ce = fit_estimator(make(v), fit, split)
            finally:
                hedge.combination_bins = SECONDS_BINS
            print(f"variant {v}; η per bin {np.round(ce.eta_, 4).tolist()}")
            diagnose(ce, scored[0])
            return
        print("| variant | max | mean | " + " | ".join(conds) + " | best classical | s |")
        for v in a.variants.split(","):
            t0 = time.time()
            hedge.combination_bins = union_bins if "union" in v.split("+") else SECONDS_BINS
            if "timed" in v.split("+"):
                hedge.discounted_means = timed_means
            try:
                ce = fit_estimator(make(v), fit, split)
                ratios, best = [], []
                for streams in scored:
                    outs = [ce.estimate_all(s) for s in streams]
                    r = {n: lost_rmse(streams, outs, n) for n in CLASSICAL}
                    best.append(min(r, key=r.get))
                    ratios.append(lost_rmse(streams, outs, "combined") / r[best[-1]])
            finally:
                hedge.combination_bins, hedge.discounted_means = SECONDS_BINS, MEANS
            print(f"| {v} | {max(ratios):.3f} | {np.mean(ratios):.3f} | "
                  + " | ".join(f"{x:.3f}" for x in ratios)
                  + f" | {', '.join(best)} | {time.time() - t0:.0f} |", flush=True)


if __name__ == "__main__":
    main()
