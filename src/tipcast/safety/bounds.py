"""A calibrated error bound on every estimate: per tick, per arm, a radius r(t) (metres) with
P(‖truth − estimate‖ ≤ r) ≥ 1 − α on the lost ticks.

Split conformal (Vovk et al.; Angelopoulos & Bates 2021, §2), Mondrian by k = frames since the last packet
(the protocol's bins, ``tipcast.protocol.metrics.GAP_BINS``) and normalised by a difficulty score σ:

    score = ‖p̂ − p‖ / (σ^β · k^ρ),     r(t) = q_bin(k) · σ^β · k^ρ · e^θ_bin(k)

(with an error head, σ^β · s(min(k, H_s))^β_s · max(k / H_s, 1)^ρ in place of σ^β · k^ρ: see below)

- σ: the EWMA (weight λ) of the damped-velocity reference's 1-step shadow error
  (``tipcast.safety.shadow.ShadowReference``), frozen at the last packet: how badly *this* surgeon's
  motion, right now, departs from the forecast. Causal (only packets ≤ t) and free. β may differ per
  k-bin. Every choice is made on validation user C only (``experiments/bound_calibration``, selection 1:
  calibrated on C's traces 100-102, scored on 103-104): λ ∈ {0.05, 0.1, 0.2, 0.35} × β ∈ {0, 0.2, …, 1}
  per bin → λ = 0.35 (the grid's largest), β = 0.4 in every bin but 31+ (0.2), mean radius/oracle over
  the bins 0.88 there (λ = 0.1, the earlier default: 0.94).
- k^ρ: inside a bin the radius still grows with k. Without it (ρ = 0) the open bin 31+ has one radius
  for outages of 31 and of 180 frames: it over-covers the short ones and misses the long ones (damped
  velocity on user C: 79 % covered beyond 60 frames, 95 % at 31–60), and the online update, whose checks
  reach k = H_fb = 60 only, sees just the part that is covered. Chosen on validation user C of Knot_Tying
  and of Needle_Passing (``experiments/bound_calibration``: calibrated on C's traces 100-102, scored on
  103-104; ρ ∈ {0, 0.25, 0.5, 0.75, 1}): ρ = 0.75, the coverage beyond 60 frames nearest 95 % on both
  tasks (KT 94.4 %, NP 96.1 %; ρ = 0: 79.0 %, 91.8 %), every shorter band unchanged (±0.5 point). A
  calibration file without ``k_power`` (older) loads with ρ = 0, the radius it was calibrated for.
- q_bin: the conformal quantile ⌈(n+1)(1−α)⌉-th smallest score of the bin, on calibration streams of
  validation user C only (fresh traces of all nine conditions) — ``tipcast.safety.conformal.calibrate``.
- θ: the online adaptive update (adaptive conformal inference, Gibbs & Candès 2021, on a log-scale
  multiplier per bin and arm rather than on α, so the lookup stays one number). At each received tick
  the bounded estimator's *own* shadows are checked: the ``lost_table`` it had at each anchor h = 1..H_fb
  ticks back (what it would have output at k = h had every later packet been lost: a formula on a
  classical estimator's state, a neural model's forecast, the combination's weights on its candidates'
  tables) is a lost tick at k = h that the bound would have covered or missed (with the σ it had at that
  anchor, θ now), against the bound's own ``quantiles``; θ_bin ← θ_bin + γ·(miss rate − α). The long-run
  miss rate of those checks → α whatever the user, task or network; θ survives ``reset`` (a live receiver
  runs on from one trial to the next). ``gamma=0`` switches the update off. Defaults chosen on user C
  (calibrated on Knot_Tying C's traces 100-102, scored on KT C's and Needle_Passing C's 103-104): γ = 0.02,
  H_fb = 60 (so the open bin 31+ is checked on outages longer than its lower edge). Measured and not
  shipped (removed; their numbers stay in BENCHMARKS.md and docs/results/safety): checking the
  damped-velocity reference's shadows instead of the estimator's own (``feedback="reference"``, with the
  reference's own quantiles: the Informer over-covered c1, c4 on E, I at 96.1-96.3 %; own feedback: the
  Informer's coverage nearer 95 % on 14 of 18 (task, condition) pairs of user C), checking each shadow
  at θ as it was after its anchor (``theta_at_anchor``: bursts 0.2-0.85 point above the band on KT C), and
  restarting θ with every stream (``carry=False``: NP C over-covers).
  For damped velocity the own shadows are the reference's. Live, the table of a received tick is taken in
  ``prepare`` (after a neural forward that runs there anyway), or before the estimator's next step if
  ``prepare`` was skipped; offline ``Estimator.lost_tables`` gives a whole stream's (batched for the
  neural model).

- The error head (an estimator with one, ``Estimator.error_head_steps`` = H_s > 0: the Informer, and
  ``combined`` around it; ``tipcast.neural.error_head``): the network's own Gaussian-NLL scale s(h) per
  forecast step and arm, read off its hidden state at the anchor, multiplies the radius as s(min(k, H_s))^β_s
  (β_s = ``scale_power``), and the growth with k becomes max(k / H_s, 1)^ρ (s itself grows with k up to
  H_s). The same factor of each anchor normalises the calibration scores and the online update's shadows.
  Chosen on validation user C (``experiments/bound_error_head``, then the shipped bound with its online
  update):
  the head alone is a worse score than σ; σ and the head with β_s = 0.5 are narrower than σ alone at the
  same coverage on 26 of 27 (seed, condition) cells (static), and with the online update the Informer's
  radius is 1–4 % narrower on c1..c6 of KT C at the same Σ|cov − 95| (5.0), and on Needle_Passing C narrower
  on every condition with Σ|cov − 95| 6.6 → 4.4 (``experiments/bound_error_head``; on the test users E, I
  it is about neutral, radius / oracle −0.03 to +0.05). Live, the scales come with the lost table
  (``prepare``); offline ``Estimator.lost_tables_and_scales`` gives both from one batched pass. A calibration
  without ``scale_power`` (older files) loads without the head.

Received ticks: the packet is the truth, so r = ‖p̂ − packet‖ (0 for the classical estimators, which
output the packet). Before the first packet r = ∞ (nothing known; not scored).

Everything is O(H) numpy on (H, 2) arrays per tick and the state is plain data (``to_dict``/``from_dict``).
Only the radius is on the critical path; the O(H) shadow work of a tick runs in ``prepare`` after it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from tipcast.kinematics.schema import FRAME_RATE_HZ, SCHEMA
from tipcast.protocol.metrics import GAP_BINS, gap_bins
from tipcast.safety.shadow import ShadowReference, arm_norms

#: upper edge (inclusive) of each Mondrian bin of k at 30 Hz; the last bin is open (``bin_edges``: any rate)
BIN_EDGES = np.array([hi for _, _, hi in GAP_BINS[:-1]])
#: β per bin, chosen on user C (see above): 0.4, and 0.2 in the open bin 31+
DEFAULT_POWER = (0.4,) * (len(GAP_BINS) - 1) + (0.2,)
#: ρ, the radius's growth with k inside a bin, chosen on user C (see above)
DEFAULT_K_POWER = 0.75
#: what the online update checks: the bounded estimator's own shadows (``Estimator.lost_table`` at each
#: anchor); the one feedback left (``ConformalBound.feedback``, read by the live and offline drivers)
DEFAULT_FEEDBACK = "own"
#: calibration-file keys of the variants that were measured and removed, with the value every shipped
#: calibration has (a file with another value is refused: its radius cannot be reproduced any more)
REMOVED = {"carry": True, "theta_at_anchor": False}
#: β_s per bin, the exponent of the error head's s in the radius of an estimator that has a head (see
#: above): 0.5 in every bin (0 in the open bin 31+ was tried on user C: Σ|cov − 95| 21.4 over KT C and NP C,
#: seeds 0-1, against 20.1; BENCHMARKS.md "A distributional head")
DEFAULT_SCALE_POWER = (0.5,) * len(GAP_BINS)


@functools.lru_cache(maxsize=16)
def bin_edges(rate_hz: float = FRAME_RATE_HZ) -> np.ndarray:
    """Upper edges (inclusive, ticks) of the Mondrian bins at ``rate_hz``: the gap bins, whose edges are in
    seconds (``protocol.metrics.gap_bins``); at 30 Hz ``BIN_EDGES``."""
    out = np.array([hi for _, _, hi in gap_bins(rate_hz)[:-1]])
    out.flags.writeable = False  # shared by the cache
    return out


def k_bin(k: np.ndarray | int, rate_hz: float = FRAME_RATE_HZ) -> np.ndarray:
    """Index of the gap bin of k >= 1 ticks at ``rate_hz`` (vectorised)."""
    return np.searchsorted(bin_edges(float(rate_hz)), np.asarray(k), side="left")


def conformal_quantile(scores: np.ndarray, alpha: float) -> float:
    """The split-conformal quantile: the ⌈(n+1)(1−α)⌉-th smallest score (∞ when n is too small)."""
    n = len(scores)
    rank = math.ceil((n + 1) * (1.0 - alpha))
    if rank > n:
        return math.inf
    return float(np.partition(scores, rank - 1)[rank - 1])


@dataclass(frozen=True)
class BoundConfig:
    """What the bound is calibrated with, as shipped (module docstring: how each was chosen on user C).

    ``power`` β and ``scale_power`` β_s: one number for every k-bin or one per bin; ``scale_horizon`` H_s,
    the error head's steps (required with ``scale_power`` > 0)."""

    alpha: float = 0.05
    lam: float = 0.35  # the EWMA weight of σ (``ShadowReference``)
    power: float | Sequence[float] = DEFAULT_POWER
    k_power: float = DEFAULT_K_POWER  # ρ
    gamma: float = 0.02  # the online update's step (0: off)
    feedback_horizon: int = 60  # H_fb, the shadows' horizons checked by the online update
    scale_power: float | Sequence[float] = 0.0
    scale_horizon: int = 0


class ConformalBound:
    """Online radius per arm: ``reset`` per stream, then ``step(frame, estimate)`` every tick (causal).

    ``gain``, ``tau``: the damped-velocity reference (σ's shadows); ``config``: ``BoundConfig``;
    ``quantiles`` (one per GAP_BINS bin) and ``sigma_default`` (2,) come from ``calibrate``;
    ``sigma_default`` stands in for σ until the stream's first 1-step shadow; ``rate_hz``: the rate of the
    ticks it bounds (its bins are in seconds, ``k_bin``).
    """

    #: what the online update checks (module docstring): always the bounded estimator's own shadows
    feedback = DEFAULT_FEEDBACK

    def __init__(self, gain: float, tau: float, config: BoundConfig | None = None,
                 quantiles: Sequence[float] | None = None,
                 sigma_default: np.ndarray | Sequence | None = None, rate_hz: float = FRAME_RATE_HZ) -> None:
        c = BoundConfig() if config is None else config
        self.rate_hz = float(rate_hz)
        if not 0 < self.rate_hz < math.inf:
            raise ValueError(f"ConformalBound: rate_hz must be > 0, got {rate_hz}")
        if not 0.0 < c.alpha < 1.0:
            raise ValueError(f"ConformalBound: alpha must be in (0, 1), got {c.alpha}")
        if c.gamma < 0 or c.feedback_horizon < 1:
            raise ValueError(f"ConformalBound: need gamma >= 0 and feedback_horizon >= 1, got {c.gamma}, "
                             f"{c.feedback_horizon}")
        sp = np.broadcast_to(np.asarray(c.scale_power, float), (len(GAP_BINS),)).copy()
        if np.any(sp < 0) or (np.any(sp > 0) and c.scale_horizon < 1):
            raise ValueError(f"ConformalBound: need scale_power >= 0 and, with it, scale_horizon >= 1 (the "
                             f"error head's steps), got {c.scale_power}, {c.scale_horizon}")
        self.config = c
        self.alpha, self.gamma = float(c.alpha), float(c.gamma)
        # β per k-bin (one number is every bin's): how strongly the difficulty scales the radius there
        self.power = np.broadcast_to(np.asarray(c.power, float), (len(GAP_BINS),)).copy()
        # ρ: the radius grows as k^ρ inside each bin (the scores are err / (σ^β k^ρ)), so a wide bin's
        # radius is not one number for its short and its long outages (see the module docstring)
        self.k_power = float(c.k_power)
        # β_s and H_s: with an error head (scale_power > 0) the radius is also scaled by the head's
        # s(min(k, H_s))^β_s at the anchor, and the growth with k is max(k / H_s, 1)^ρ (s grows with k
        # up to H_s itself)
        self.scale_power, self.scale_horizon = sp, int(c.scale_horizon)
        self._scaled = bool(np.any(sp > 0))  # read per tick (``_radius``, ``owes_table``): computed once
        self._theta = np.zeros((len(GAP_BINS), 2))  # per bin, per arm: log-scale of the ACI update
        # a tick whose shadow work waits (``prepare``): its frame, its lost table and error scales
        self._pending: list | None = None
        self.reference = ShadowReference(gain, tau, c.feedback_horizon, c.lam)
        self.quantiles = None if quantiles is None else np.asarray(quantiles, float)
        self.sigma_default = np.full(2, 1e-3) if sigma_default is None else np.asarray(sigma_default, float)
        # one-hot (bin, horizon): which Mondrian bin the shadow of each horizon h = 1..H_fb checks
        h_bins = self.k_bin(np.arange(1, c.feedback_horizon + 1))
        self._bin_of_h = (np.arange(len(GAP_BINS))[:, None] == h_bins[None, :]).astype(float)
        self.reset()

    def k_bin(self, k: np.ndarray | int) -> np.ndarray:
        """The Mondrian bin of k >= 1 ticks: the protocol's bins *in ticks* (1, 2, ..., 31+) at every rate,
        not the report's bins in seconds. Why: the scores must be exchangeable within a bin, and the first
        ticks after a packet differ most (at 250 Hz the first 33 ms bin holds k = 1..8, whose errors differ
        ~10x; a real loss is mostly k = 1 while calibration and the online update see every k): bins in
        seconds covered 97.1-99.6 % on c1..c6 at 250 Hz, these 94.6-95.2 % (experiments/rates). The growth
        over time beyond the bins is k^ρ; ``rate_hz`` still ties the calibration to its ticks."""
        return k_bin(k)

    @property
    def calibrated(self) -> bool:
        return self.quantiles is not None

    @property
    def scaled(self) -> bool:
        """Whether the radius uses an error head's scales (the estimator must supply them)."""
        return self._scaled

    def k_factor(self, k: np.ndarray | int) -> np.ndarray:
        """The radius's growth with k (≥ 1): k^ρ, or max(k / H_s, 1)^ρ with an error head."""
        k = np.asarray(k, float)
        return (np.maximum(k / self.scale_horizon, 1.0) if self.scaled else k) ** self.k_power

    def scale_factor(self, scales: np.ndarray, k: np.ndarray | int) -> np.ndarray:
        """s(min(k, H_s))^β_s(bin of k) from an anchor's (H_s, 2) scales (or (n, H_s, 2) with k (n,)):
        (…, 2)."""
        k = np.asarray(k)
        col = np.minimum(k, self.scale_horizon) - 1
        rows = scales[col] if scales.ndim == 2 else scales[np.arange(len(k)), col]
        beta = self.scale_power[self.k_bin(k)]
        return rows ** (beta[..., None] if beta.ndim else beta)

    @property
    def theta(self) -> np.ndarray:
        """(bins, 2) the online update's log-multipliers, with any deferred tick's update applied."""
        self.prepare()
        return self._theta

    @theta.setter
    def theta(self, value: np.ndarray) -> None:
        self.prepare()
        self._theta = np.asarray(value, float)

    def reset(self) -> None:
        """Forget the stream; the online update's θ is kept (a live receiver runs on)."""
        self.prepare()  # the last tick's update belongs to the stream that ends (θ carries it on)
        self.reference.reset()
        H = self.reference.horizon
        # a ring of the last H ticks' lost tables (slot ``_head`` is the newest tick's; a lost tick's slot
        # keeps stale numbers that the reference's anchor mask never lets through)
        self._tables = np.zeros((H, H, 6))
        # with an error head: the same ring of the anchors' scales, and the newest anchor's
        self._scales = np.ones((H, max(self.scale_horizon, 1), 2))
        self._s_anchor = np.ones((max(self.scale_horizon, 1), 2))
        self._head = 0
        self._steps = np.arange(H)  # column h−1 of the anchor h ticks back: its forecast for now
        self._k = -1  # frames since the last packet; -1 before the first one

    def difficulty(self) -> np.ndarray:
        """σ (2,): the 1-step shadow EWMA so far (the calibration's median before the first shadow)."""
        self.prepare()
        return self._sigma()

    def _sigma(self) -> np.ndarray:
        s = self.reference.sigma[0]
        return np.where(np.isnan(s), self.sigma_default, s)

    def _radius(self, k: int, sigma: np.ndarray, theta: np.ndarray) -> np.ndarray:
        assert self.quantiles is not None
        b = int(self.k_bin(k))
        r = self.quantiles[b] * sigma ** self.power[b] * float(self.k_factor(k)) * np.exp(theta[b])
        return r * self.scale_factor(self._s_anchor, k) if self.scaled else r

    def step(self, frame: np.ndarray | None, estimate: np.ndarray, table: np.ndarray | None = None,
             scales: np.ndarray | None = None) -> np.ndarray:
        """Consume tick t; return the (2,) radius (metres) of ``estimate`` at t.

        ``table`` (at a received tick): the estimator's ``lost_table(feedback_horizon)``
        after this tick, its own shadow forecasts from this anchor; it may come later, by ``supply_table``
        before ``prepare`` (a neural forecast is then off the critical path too).

        The tick's shadow work (the reference's scoring and the online update, O(H) numpy) changes only
        what *later* ticks use, so it is deferred: ``prepare`` runs it between ticks, off the critical
        path, and the next ``step`` (or any read of θ / σ) runs it first if ``prepare`` was not called.
        The numbers are the same either way (tested). ``scales`` (with an error head, at a received
        tick): the estimator's ``error_scales()`` after this tick; like ``table``, it may come by
        ``supply_table``."""
        self.prepare()
        self._pending = [frame, table, scales]
        if frame is not None:
            self._k = 0
            return arm_norms(estimate - frame[SCHEMA.psm_position])
        if self._k < 0:
            return np.full(2, np.inf)
        self._k += 1
        if not self.calibrated:
            return np.full(2, np.nan)
        # σ is not changed by a lost tick's (deferred) reference step, so reading it first is exact
        return self._radius(self._k, self._sigma(), self._theta)

    def supply_table(self, table: np.ndarray | None, scales: np.ndarray | None = None) -> None:
        """The last received tick's lost table and error scales (with an error head), when ``step`` did not
        get them."""
        pending = self.__dict__.get("_pending")
        if pending is not None and pending[0] is not None:
            if table is not None:
                pending[1] = table
            if scales is not None:
                pending[2] = scales

    @property
    def owes_table(self) -> bool:
        """Whether the last tick was received and its lost table or its error scales (with an error head)
        are not given yet."""
        pending = self.__dict__.get("_pending")
        return (pending is not None and pending[0] is not None
                and (pending[1] is None or (self.scaled and pending[2] is None)))

    def prepare(self) -> None:
        """Run the last tick's deferred shadow work (see ``step``); a no-op when nothing waits."""
        pending = self.__dict__.get("_pending")
        if pending is None:
            return
        self._pending = None
        frame, table, scales = pending
        if frame is None:
            # the tick takes a slot (no anchor: the reference's mask excludes it)
            self._head = (self._head + 1) % len(self._tables)
            self.reference.step(None)
            return
        table, scales = self._checked(table, scales)  # before any state moves
        # the anchor h ticks back sits h−1 slots before the newest: its step-h forecast, for h = 1..H
        slots = (self._head - self._steps) % len(self._tables)
        own_err = arm_norms(self._tables[slots, self._steps] - frame[SCHEMA.psm_position])
        adapt = self.gamma > 0 and self.calibrated
        if adapt:  # σ (and s) as they were after each anchor: what a real outage from there would have used
            sigma = self.reference.anchor_sigma
            anchor_scales = self._scales[slots] if self.scaled else None
        self.reference.step(frame)
        self._head = (self._head + 1) % len(self._tables)  # the tick's slot
        self._tables[self._head] = table
        if self.scaled:
            self._scales[self._head] = scales
            self._s_anchor = scales
        if adapt and self.reference.shadow_ok.any():
            self._adapt(sigma, own_err, anchor_scales)

    def _checked(self, table: np.ndarray | None, scales: np.ndarray | None
                 ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """A received tick's lost table and error scales (with a head), checked."""
        if table is None:
            raise ValueError("ConformalBound: a received tick needs the estimator's lost_table (step(..., "
                             "table) or supply_table before prepare)")
        table = np.asarray(table, float)
        if table.shape != self._tables.shape[1:]:
            raise ValueError(f"ConformalBound: a lost table of shape {table.shape}, expected "
                             f"{self._tables.shape[1:]} (the estimator's lost_table(feedback_horizon))")
        if self.scaled:
            if scales is None:
                raise ValueError("ConformalBound: a received tick needs the estimator's error_scales (its "
                                 "error head's; step(..., scales=...) or supply_table before prepare)")
            scales = np.asarray(scales, float)
            if scales.shape != self._s_anchor.shape:
                raise ValueError(f"ConformalBound: error scales of shape {scales.shape}, expected "
                                 f"{self._s_anchor.shape} (the head's steps H_s, 2 arms)")
        return table, scales

    def _adapt(self, sigma: np.ndarray, errors: np.ndarray, scales: np.ndarray | None = None) -> None:
        """ACI per bin: each shadow forecast from h = 1..H_fb ticks back is a lost tick at k = h that the
        bound would have covered or missed; θ_bin ← θ_bin + γ · (miss rate of the bin's shadows − α)."""
        ref = self.reference
        ok = ref.shadow_ok
        H = len(ok)
        sig = np.where(np.isnan(sigma), self.sigma_default, sigma)
        q = self.quantiles
        assert q is not None
        hb = self.k_bin(np.arange(1, H + 1))
        h = np.arange(1, H + 1)
        r = q[hb, None] * sig ** self.power[hb, None] * self.k_factor(h)[:, None]
        if scales is not None:  # (H, H_s, 2): the anchor h ticks back's scales, at its step h
            r = r * self.scale_factor(scales, h)
        r = r * np.exp(self._theta[hb])  # the products in ``bound_stream``'s order: the same floats
        miss = (errors > r) & ok[:, None]
        counts = self._bin_of_h @ ok.astype(float)  # (bins,)
        misses = self._bin_of_h @ miss.astype(float)  # (bins, 2)
        seen = counts > 0
        self._theta[seen] += self.gamma * (misses[seen] / counts[seen, None] - self.alpha)

    def to_dict(self) -> dict[str, Any]:
        """The calibration (not the per-stream state) as JSON-able plain data. It also writes the removed
        variants' keys at their shipped values (``REMOVED``, ``feedback``), so an older tipcast reads the
        file as this one does."""
        c = asdict(self.config)
        return {"kind": "mondrian-normalised-conformal", **c, "power": self.power.tolist(),
                "scale_power": self.scale_power.tolist(), "gain": self.reference.gain,
                "tau": self.reference.tau, "feedback": self.feedback, **REMOVED,
                "bins": [label for label, _, _ in GAP_BINS],
                "quantiles": None if self.quantiles is None else [float(q) for q in self.quantiles],
                "sigma_default": self.sigma_default.tolist(), "rate_hz": self.rate_hz}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ConformalBound:
        """The bound of ``to_dict``'s output, or of an older file: without ``k_power`` (ρ = 0, the radius it
        was calibrated for), ``scale_power`` (no error head), ``feedback`` (older files checked the
        reference's shadows, a variant since removed: they load with the estimator's own, the quantiles
        unchanged); ``ref_quantiles`` (that variant's) is ignored. A removed variant at another value than
        the shipped one (``REMOVED``) is refused."""
        if d.get("bins") != [label for label, _, _ in GAP_BINS]:
            raise ValueError(f"ConformalBound.from_dict: bins {d.get('bins')} differ from GAP_BINS")
        for key, shipped in REMOVED.items():
            if d.get(key, shipped) != shipped:
                raise ValueError(f"ConformalBound.from_dict: {key}={d[key]!r} is a variant that was removed "
                                 f"(only {key}={shipped!r} ships); calibrate the bound again")
        config = BoundConfig(alpha=d["alpha"], lam=d["lam"], power=_as_tuple(d["power"]),
                             k_power=d.get("k_power", 0.0), gamma=d["gamma"],
                             feedback_horizon=d["feedback_horizon"],
                             scale_power=_as_tuple(d.get("scale_power", 0.0)),
                             scale_horizon=d.get("scale_horizon", 0))
        # a file written before the rate was recorded bounds JIGSAWS' 30 Hz ticks
        return cls(d["gain"], d["tau"], config, quantiles=d["quantiles"], sigma_default=d["sigma_default"],
                   rate_hz=d.get("rate_hz", FRAME_RATE_HZ))


def _as_tuple(x: float | Sequence[float]) -> float | tuple[float, ...]:
    return x if isinstance(x, int | float) else tuple(x)
