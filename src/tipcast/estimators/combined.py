"""Online combination of a learned estimator and the classical ones, by shadow errors per k-bin.

At every received tick t the receiver learns the truth p_t, so it can score, for free and causally, what
each candidate would have output at t had the packets s+1..t been lost, for the shadow anchors s = t − k
(k = 1..K_max): a "shadow error". For the classical candidates the lost-tick output k ticks after an anchor
is a formula on their state at s (hold-last p; linear p + k·slope; velocity / damped velocity p + c(k)·v;
Kalman row 0 of F^k times the posterior state); for the neural one its forecast from anchor s (beyond its
horizon H its own rule: prior + w(k) × the step-H correction). Each candidate's forecasts from s are kept as
one (J, K_max, 6) table, so a shadow update is a gather.

Weights, per bin b of k (the protocol's gap bins, split at H; one more bin for k > H): exponentially
weighted errors, i.e. Hedge on discounted losses. With ℓ_{b,j}(t) = min(1, ‖shadow error‖² / c_b²) ∈ [0, 1]
(the mean over the tick's shadow anchors in bin b) and L_b ← γ·L_b + ℓ_b at every tick that scores bin b,
candidate j gets w_{b,j} ∝ exp(−η·L_{b,j}); a lost tick k frames after the last packet outputs Σ_j w_{b(k),j}
· (candidate j's own estimate). L starts at a mean loss (``start``) times the memory 1/(1 − γ): the
state it would have in steady state there. For γ = 1 this is Hedge with a fixed η, whose
regret against the best single candidate after n scored ticks is ≤ ln(J)/η + η·n/8 (Cesa-Bianchi & Lugosi,
Prediction, Learning and Games, Thm 2.2; convex loss, so the weighted mean does at least as well as Hedge's
random pick); γ < 1 applies the same rule to the last ≈ 1/(1 − γ) scored ticks, so it can follow a
candidate that becomes better mid-stream (a tracking trade-off: no bound is claimed for it). η and γ are
fixed per bin, chosen on the weight streams (validation user C) from a small grid by the squared error the
combination would have had on that bin's shadow samples (plentiful in every bin, unlike real outages).

Beyond the neural horizon the neural candidate keeps (a share of) its last correction; when that goes
stale its shadow errors in the bins > H grow and the weights move to the best classical candidate there.
Past k_max no shadow vouches for anything: only the candidates whose extrapolation saturates (hold-last,
damped velocity, the neural one: ``bounded_``) keep weight there (linear, velocity, Kalman run away).

Candidates: by default the neural model and damped velocity (``DEFAULT_CLASSICAL``; with no neural model all
six classical, ``classical=None``), γ = 0.999 in every bin (``discount=None``: per bin from the grid), chosen
on user C (experiments/combined): within −2.3 / +1.2 % of the bare model on every condition of both tasks.
``rule="stack"`` (``estimators.stacking``), ``prior_ticks``: not chosen (experiments/combined_variants);
``start``: not chosen (``STARTS``).

Time is in seconds (``k_max_s``, ``shadow_every_s``; γ is per 1/30 s, γ^(30/rate) per tick at the
streams' rate): the bins, K_max and the memory are the same stretch of time at any rate. Wiring: registry
name ``combined``; ``tipcast evaluate --checkpoint`` scores it beside the bare model; the live path runs it
by default (``--bare``: the model alone). ``with_model`` (``tipcast.runtime.export.with_backend``) runs the
neural candidate on an exported model; ``peek_lost`` gives the next lost tick's estimate for the safe output.

Cost: O(J · K_max / m) per received tick (anchors every m-th tick, ``shadow_every_``) plus the candidates'
O(1) steps; a lost tick is one weighted sum. Shadow scoring is deferred to ``prepare`` (after the tick's
estimate is out). ``step`` is the reference; ``estimate`` the same numbers, neural forecasts batched.
Fitted: ``candidates_`` (the neural one first), ``names_``, ``bins_``, ``scale2_``, ``eta_``, ``discount_``,
``bounded_``, ``ref_``, ``tuning_``, ``mean_position_``, ``rate_hz_``, ``k_max_``, ``shadow_every_`` (ticks
at that rate), ``init_state_`` (starting losses; ``rule="stack"``: least-squares sums)."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any, Self

import numpy as np

from tipcast.estimators import hedge
from tipcast.estimators.base import N_TARGETS, Estimator
from tipcast.estimators.classical import CLASSICAL_ESTIMATORS
from tipcast.estimators.extrapolation import DampedVelocity, HoldLast, LinearExtrapolation
from tipcast.estimators.kalman import KalmanFilter
from tipcast.estimators.neural import NeuralEstimator
from tipcast.estimators.shadow_laws import shadow_law, shadow_tables, stream_pieces
from tipcast.estimators.stacking import fit_stack, reference_index, stack_values, stack_weights
from tipcast.kinematics.schema import FRAME_RATE_HZ, SCHEMA, ticks
from tipcast.network.stream import ReceivedStream, stream_rate

#: the classical candidates whose lost-tick output levels off: during an outage the weights are the ones
#: from before it, and one that extrapolates without bound (linear, velocity, Kalman) ruins a long burst
LEVELING = ("hold-last", "damped-velocity")
#: the defaults, selected on user C of Knot_Tying and Needle_Passing (``experiments/combined``, its grid):
#: damped velocity beside the model (hold-last cost up to 6 points on Knot_Tying's b3), one γ = 0.999 for
#: every bin (~1000 ticks of 1/30 s; η per bin): the least worst-condition ratio to the bare model (1.012)
DEFAULT_CLASSICAL = ("damped-velocity",)
DEFAULT_DISCOUNT = 0.999  # per 1/30 s (one JIGSAWS tick)
ETA_GRID = (0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)
DISCOUNT_GRID = (0.9, 0.97, 0.99, 0.997, 0.999)
#: how the shadow errors become weights: "hedge" (exponentially weighted losses, convex weights) or "stack"
#: (per-bin least squares, ``tipcast.estimators.stacking``)
RULES = ("hedge", "stack")
#: Hedge's starting losses: the weight streams' own (user C, on whom η, γ are then chosen; the default) or
#: the training users' (η, γ then chosen for a user the start has not seen, as a new user is); "training"
#: was measured and not chosen (experiments/other_robot/heldout.py: no gain at 250 Hz, mixed at 100 Hz)
STARTS = ("weights", "training")


class CombinedEstimator(Estimator):
    """``CombinedEstimator(neural=NeuralEstimator.from_checkpoint(run)).fit(train, weight_streams=val)``."""

    name = "combined"

    def __init__(self, neural: NeuralEstimator | None = None, classical: Sequence[str] | None = None,
                 eta: float | None = None, discount: float | None = DEFAULT_DISCOUNT, k_max_s: float = 2.0,
                 shadow_every_s: float = 8 / FRAME_RATE_HZ, loss_scale: float = 2.0, rule: str = "hedge",
                 prior_ticks: float | None = None, start: str = "weights") -> None:
        if not (k_max_s > 0 and shadow_every_s > 0 and loss_scale > 0):
            raise ValueError(f"combined: need k_max_s > 0, shadow_every_s > 0, loss_scale > 0; got "
                             f"{k_max_s}, {shadow_every_s}, {loss_scale}")
        if eta is not None and eta <= 0 or discount is not None and not 0 < discount < 1:
            raise ValueError(f"combined: need eta > 0 and 0 < discount < 1, got {eta}, {discount}")
        if prior_ticks is not None and prior_ticks <= 0:
            raise ValueError(f"combined: prior_ticks must be > 0 (None: the steady state), got {prior_ticks}")
        if rule not in RULES or start not in STARTS:
            raise ValueError(f"combined: rule must be one of {RULES} and start one of {STARTS}, "
                             f"got {rule!r}, {start!r}")
        if neural is None and classical is not None and not classical:
            raise ValueError("combined: no candidate (give a neural estimator or classical names)")
        unknown = [n for n in classical or () if n not in CLASSICAL_ESTIMATORS]
        if unknown:
            raise ValueError(f"combined: unknown classical candidate(s) {unknown}; expected names from "
                             f"{', '.join(CLASSICAL_ESTIMATORS)}")
        self.neural, self.classical = neural, classical  # stored as given (scikit-learn's contract)
        self.eta, self.discount, self.k_max_s = eta, discount, k_max_s
        self.shadow_every_s, self.loss_scale, self.rule = shadow_every_s, loss_scale, rule
        self.prior_ticks = prior_ticks  # the start counts as this many scored ticks (None: 1/(1 − γ))
        self.start = start

    # -- fitting --------------------------------------------------------------------------------------------
    def fit(self, streams: Sequence[ReceivedStream],
            weight_streams: Sequence[ReceivedStream] | None = None) -> Self:
        """Fit the classical candidates (and the neural one's mean position) on ``streams``; fit the loss
        scale, the starting weights and η, γ on ``weight_streams`` (validation user C; default: ``streams``).
        """
        self._weight_streams = None if weight_streams is None else list(weight_streams)
        try:
            return super().fit(streams)
        finally:
            del self._weight_streams

    def _fit(self, streams: list[ReceivedStream]) -> dict[str, Any]:
        cands: list[Estimator] = []
        if self.neural is not None:
            # an unfitted copy sharing the network (``sklearn.base.clone``'s): the given one stays as it was
            cands.append(type(self.neural)(**self.neural.get_params(deep=False)).fit(streams))
        names = ((DEFAULT_CLASSICAL if self.neural is not None else tuple(CLASSICAL_ESTIMATORS))
                 if self.classical is None else self.classical)
        cands += [CLASSICAL_ESTIMATORS[n]().fit(streams) for n in names]
        for c in cands:
            # unguarded inside: the combination's own gate admits their frames and clips the output
            c.set_gate(None)
        rate = stream_rate(streams, "combined")
        K, m = ticks(self.k_max_s, rate, minimum=1), ticks(self.shadow_every_s, rate, minimum=1)
        H = cands[0].feature_config.horizon if self.neural is not None else K
        bins = hedge.combination_bins(H, K, rate)
        # candidates whose extrapolation saturates (hold-last, damped velocity, the neural one): past k_max
        # no shadow vouches, and only these are safe over an outage of any length, so only they keep weight
        bounded = np.array([isinstance(c, HoldLast | DampedVelocity | NeuralEstimator) for c in cands])
        fitted = {"candidates_": cands, "names_": tuple(c.name for c in cands), "bins_": bins,
                  "rate_hz_": rate, "k_max_": K, "shadow_every_": m,
                  "laws_": [shadow_law(c, np.arange(1, K + 1)) for c in cands],
                  "bounded_": bounded if bounded.any() else np.ones(len(cands), bool)}
        pieces = [self._pieces(fitted, s) for s in (self._weight_streams or streams)]
        nb, J = len(bins), len(cands)
        e2 = hedge.by_bin(pieces, nb)
        # c_b: loss_scale × the RMS shadow error of the median candidate in the bin
        scale2 = np.array([self.loss_scale**2 * np.median(x.mean(axis=0)) if len(x) else 1.0 for x in e2])
        scale2 = np.maximum(scale2, 1e-12)
        fitted.update(scale2_=scale2, ref_=reference_index(fitted["bounded_"]))
        # γ and η are per 1/30 s (exactly themselves at 30 Hz): γ^(30/rate) per tick keeps the memory's length
        # in seconds, and η·30/rate the weights' sharpness, since L then sums rate/30 times as many ticks
        w = FRAME_RATE_HZ / rate
        gammas = tuple(g**w for g in (DISCOUNT_GRID if self.discount is None else (self.discount,)))
        if self.rule == "stack":
            return {**fitted, **fit_stack(pieces, nb, J, fitted["ref_"], fitted["bounded_"], gammas,
                                          self.prior_ticks)}
        etas = tuple(e * w for e in (ETA_GRID if self.eta is None else (self.eta,)))
        # the training start: as many training streams as weight streams, evenly spaced (shadows cost)
        own = ([self._pieces(fitted, s) for s in streams[::max(1, len(streams) // len(pieces))]]
               if self.start == "training" and self._weight_streams else None)
        init = None if own is None else hedge.start_losses(hedge.by_bin(own, nb), scale2, J)
        return {**fitted, **hedge.fit_hedge(pieces, e2, scale2, etas, gammas, self.prior_ticks, init)}

    def fitted_params(self) -> dict[str, float]:
        self._check_fitted("fitted_params")
        etas = {} if self.rule == "stack" else {f"eta_{lo}-{hi}": float(e)
                                                 for (lo, hi), e in zip(self.bins_, self.eta_, strict=True)}
        gammas = zip(self.bins_, self.discount_, strict=True)
        return {**etas, **{f"discount_{lo}-{hi}": float(g) for (lo, hi), g in gammas}}

    def with_model(self, model: Any, **params: Any) -> CombinedEstimator:
        """A copy whose neural candidate runs ``model`` (e.g. its ONNX or TorchScript export; ``params`` go to
        that candidate's ``NeuralEstimator.with_model``) with everything else of this one: the fitted scales,
        starting losses, η, γ, the gate and (copies of) the classical candidates."""
        self._check_fitted("with_model")
        if not isinstance(self.candidates_[0], NeuralEstimator):
            raise ValueError("combined: with_model needs a neural candidate (built with neural=...)")
        neural = self.candidates_[0].with_model(model, **params)
        out = type(self)(**{**self.get_params(deep=False), "neural": neural})
        fitted = {k: v for k, v in self.__dict__.items() if k.endswith("_") and not k.startswith("_")}
        cands = [neural, *(copy.deepcopy(c) for c in self.candidates_[1:])]
        out.__dict__.update({**fitted, "candidates_": cands, "names_": tuple(c.name for c in cands)})
        out.reset()
        return out

    # -- the whole stream, batched ------------------------------------------------------------------------
    def _pieces(self, f: dict[str, Any], stream: ReceivedStream) -> dict[str, np.ndarray]:
        """What the weights do not change (``shadow_laws.stream_pieces``) for fitted attributes ``f``."""
        return stream_pieces(f["candidates_"], f["laws_"], f["bins_"], f["k_max_"], f["shadow_every_"],
                             self._far_weight(f["candidates_"], f["k_max_"]), stream)

    def _far_weight(self, cands: list[Estimator], K: int) -> np.ndarray | None:
        """The neural candidate's beyond-horizon weights at k = H+1..k_max (None: no neural candidate, or
        its rule keeps nothing there)."""
        if not cands or not isinstance(cands[0], NeuralEstimator):
            return None
        H = cands[0].feature_config.horizon
        return cands[0].beyond_weight(np.arange(H + 1, max(K, H) + 1))

    def _values(self, p: dict) -> np.ndarray:
        """(n, D) what each shadow sample adds to its bin's state: Hedge's losses, the stacking sums."""
        if self.rule == "stack":
            return stack_values(p["tab"], p["P"][p["t"]], self.ref_)
        return hedge.clipped_losses(p, self.scale2_)

    def _states(self, p: dict) -> np.ndarray:
        """(T, bins, D) the state after each tick of a stream's pieces."""
        return hedge.discounted_means(p, self._values(p), self._start(), self.discount_)

    def _start(self) -> np.ndarray:
        """The state's start × (1 − γ): the weight streams' mean per bin, counted as ``prior_ticks``."""
        n0 = 1.0 if self.prior_ticks is None else self.prior_ticks * (1.0 - self.discount_)[:, None]
        return self.init_state_ * n0

    def _weights_from(self, S: np.ndarray, b: np.ndarray, far: np.ndarray) -> np.ndarray:
        """(n, J) the weights of (n, D) states of bins ``b``; rows ``far`` (k > k_max): saturating ones."""
        if self.rule == "stack":
            return stack_weights(S, len(self.candidates_), self.ref_, self.bounded_, far)
        return hedge.hedge_weights(S, self.eta_[b], self.bounded_, far)

    def _combine_lost(self, p: dict) -> np.ndarray:
        """The combination at the lost ticks of a stream's pieces (the state: the last received tick's)."""
        if not len(p["lost"]):
            return np.zeros((0, N_TARGETS))
        b = p["bin_lost"]
        w = self._weights_from(self._states(p)[p["lost"], b], b, p["far"])
        return np.einsum("nj,njd->nd", w, p["outs"])

    def _estimate(self, stream: ReceivedStream) -> np.ndarray:
        p = self._pieces(self.__dict__, stream)
        out = np.where(stream.received[:, None], p["P"], self.mean_position_)
        out[p["lost"]] = self._combine_lost(p)
        return out

    def _lost_tables_scales(self, stream: ReceivedStream, horizon: int, scales: bool
                            ) -> tuple[np.ndarray, np.ndarray | None]:
        """``lost_table`` after every received tick, batched: the weights of each next k after tick t (the
        discounted losses once t's shadows are scored) on the candidates' own lost tables; and the neural
        candidate's error scales (the combination's difficulty score: its head reads the surgeon's motion,
        whichever candidate the weights favour)."""
        p = self._pieces(self.__dict__, stream)
        S = self._states(p)  # (T, bins, D) after each tick
        rx = np.flatnonzero(stream.received)
        out = np.full((len(stream), horizon, N_TARGETS), np.nan)
        pairs = [c.lost_tables_and_scales(stream, horizon, scales=scales and j == 0)
                 for j, c in enumerate(self.candidates_)]
        sc = pairs[0][1]
        if not len(rx):
            return out, sc
        # (n, K, J, 6): every candidate's table after each received tick
        tabs = np.stack([t[rx] for t, _ in pairs], axis=2)
        k = np.arange(1, horizon + 1)
        b = hedge.bin_of(self.bins_, self.k_max_)[np.minimum(k, self.k_max_)]
        n = len(rx)  # (n, K, J): as ``_weights_at`` per k
        w = self._weights_from(S[rx][:, b].reshape(n * horizon, -1), np.tile(b, n),
                               np.tile(k > self.k_max_, n)).reshape(n, horizon, -1)
        out[rx] = np.einsum("nkj,nkjd->nkd", w, tabs)
        return out, sc

    @property
    def error_head_steps(self) -> int:
        cands = self.__dict__.get("candidates_")
        return cands[0].error_head_steps if cands else 0

    def _error_scales(self) -> np.ndarray | None:
        self._catch_up()  # the neural candidate's scales are the ones after the last packet
        return self.candidates_[0].error_scales()

    def _error_scale_tables(self, stream: ReceivedStream) -> np.ndarray | None:
        return self.candidates_[0].error_scale_tables(stream)

    def estimate_all(self, stream: ReceivedStream) -> dict[str, np.ndarray]:
        """{name: (T, 6)} every candidate's estimate and the combination's (``self.name``), from one pass:
        a paired benchmark scores them all on the same traces at the cost of one."""
        self._check_fitted("estimate_all")
        p = self._pieces(self.__dict__, stream)
        base = np.where(stream.received[:, None], p["P"], self.mean_position_)
        out = {}
        for j, name in enumerate(self.names_):
            out[name] = base.copy()
            out[name][p["lost"]] = p["outs"][:, j]
        out[self.name] = base.copy()
        out[self.name][p["lost"]] = self._combine_lost(p)
        return out

    def weights(self, stream: ReceivedStream) -> np.ndarray:
        """(T, n_bins, J) the weights in force at every tick of ``stream`` (for figures); past k_max the
        estimate renormalises the last bin's over the saturating candidates (``bounded_``)."""
        self._check_fitted("weights")
        S = self._states(self._pieces(self.__dict__, stream))
        T, nb = S.shape[:2]
        return self._weights_from(S.reshape(T * nb, -1), np.tile(np.arange(nb), T),
                                  np.zeros(T * nb, bool)).reshape(T, nb, -1)

    # -- reference: one tick at a time ----------------------------------------------------------------------
    def _reset(self) -> None:
        for c in self.candidates_:
            c.reset()
        K, m = self.k_max_, self.shadow_every_
        R = -(-K // m) + 1
        self._tab = np.zeros((R, len(self.candidates_), K, N_TARGETS))
        self._anchor = np.full(R, -(10**9))
        self._bin = hedge.bin_of(self.bins_, K)
        self._eye = np.eye(len(self.bins_))
        self._state = self._start() / (1.0 - self.discount_)[:, None]
        self._t, self._k = 0, -1
        self._pending = -1  # ring slot whose table waits for ``_fill`` (states in ``_pending_state``)
        self._pending_shadow: tuple[int, np.ndarray] | None = None  # a received tick not yet scored
        # a received tick whose packet the candidates have not stepped on yet: (t, frame, features)
        self._pending_frame: tuple[int, np.ndarray, np.ndarray | None] | None = None

    def prepare(self) -> None:
        """Between ticks: the pending neural forecast (the newest shadow anchor's, and the neural
        candidate's own). Changes no number, only when the forward pass runs."""
        if "_pending" not in self.__dict__:
            return
        self._score_pending()
        self._fill()
        if isinstance(self.candidates_[0], NeuralEstimator):
            self.candidates_[0].prepare()

    def _fill(self) -> None:
        """Compute the pending shadow anchor's table from the states ``_store`` kept (deferred: it is the
        costly part of a received tick, and ``prepare`` runs it between ticks)."""
        if self._pending < 0:
            return
        r, (P, V, slope, kx) = self._pending, self._pending_state
        self._pending = -1
        fc = None
        if isinstance(self.candidates_[0], NeuralEstimator):
            fc = self.candidates_[0].anchor_forecast()[None]  # runs it if pending
        far_w = self._far_weight(self.candidates_, self.k_max_)
        self._tab[r] = shadow_tables(self.laws_, self.k_max_, P, V, slope, kx, fc, far_w)[0]

    def _catch_up(self) -> None:
        """Step the candidates on the last received tick's packet (deferred: a received tick outputs its
        packet, and the candidates' new states matter only from the next tick on, so ``prepare`` runs them
        off the critical path; anything that reads a candidate's state runs them first otherwise)."""
        if self._pending_frame is not None:
            t, frame, features = self._pending_frame
            self._pending_frame = None
            for c in self.candidates_:
                c.step(frame, features)
            if t % self.shadow_every_ == 0:
                self._store(t, frame)  # reads the states the candidates have just reached

    def _score_pending(self) -> None:
        """Score the last received tick's shadows (deferred: they change only the weights of later ticks,
        so ``prepare`` runs them off the critical path; the next tick runs them first otherwise). The
        candidates catch up on that tick's packet first (every caller needs their states next)."""
        self._catch_up()
        if self._pending_shadow is not None:
            t, p = self._pending_shadow
            self._pending_shadow = None
            self._shadow(t, p)

    def _step(self, frame: np.ndarray | None, features: np.ndarray | None) -> np.ndarray:
        self._score_pending()
        self._fill()  # before the neural candidate sees the next packet
        cands = self.candidates_
        t = self._t
        self._t += 1
        if frame is None:
            outs = np.stack([c.step(None, features) for c in cands])
            if self._k < 0:
                return self.mean_position_.copy()
            self._k += 1
            return self._weights_at(self._k) @ outs
        p = frame[SCHEMA.psm_position]
        self._k = 0
        self._pending_shadow = (t, p)
        # the candidates step on it in ``_catch_up`` (the features copied: a caller may reuse its buffer)
        self._pending_frame = (t, frame, None if features is None else np.array(features, float))
        return p.copy()

    def _weights_at(self, k: int) -> np.ndarray:
        """(J,) the weights a lost tick k frames after the last packet uses (past k_max: the bounded ones)."""
        b = self._bin[min(k, self.k_max_)]
        if self.rule == "stack":
            return stack_weights(self._state[b][None], len(self.bounded_), self.ref_, self.bounded_,
                                 np.array([k > self.k_max_]))[0]
        z = -self.eta_[b] * self._state[b]  # Hedge, the per-tick path: ``hedge_weights`` on one row
        w = np.exp(z - z.max())
        if k > self.k_max_:
            w = np.where(self.bounded_, w, 0.0) + 1e-300 * self.bounded_
        return w / w.sum()

    def peek_lost(self) -> np.ndarray:
        """The estimate ``step(None)`` would return now, without consuming the tick: the next k's weights on
        the candidates' own ``peek_lost`` (what the safe-output machinery asks of any estimator). It may run
        the deferred shadow table and neural forecast (``prepare``), which changes no number."""
        self._check_fitted("peek_lost")
        if self._k < 0:
            return self.mean_position_.copy()
        self._score_pending()
        self._fill()
        outs = np.stack([c.peek_lost() for c in self.candidates_])
        return self._weights_at(self._k + 1) @ outs

    def _lost_table(self, horizon: int) -> np.ndarray:
        """Each next k's weights on the candidates' own lost tables (the weights a lost run would use)."""
        if self._k < 0:
            return np.repeat(self.mean_position_[None], horizon, axis=0)
        self._score_pending()
        self._fill()
        tabs = np.stack([c.lost_table(horizon) for c in self.candidates_], axis=1)  # (horizon, J, 6)
        w = np.stack([self._weights_at(self._k + i) for i in range(1, horizon + 1)])  # (horizon, J)
        return np.einsum("kj,kjd->kd", w, tabs)

    def _shadow(self, t: int, p: np.ndarray) -> None:
        age = t - self._anchor
        slots = np.flatnonzero((age >= 1) & (age <= self.k_max_))
        if not len(slots):
            return
        k = age[slots]
        tab = self._tab[slots, :, k - 1]  # (n, J, 6): the shadow forecasts scored now
        b = self._bin[k]
        if self.rule == "stack":
            vals = stack_values(tab, np.broadcast_to(p, (len(k), N_TARGETS)), self.ref_)
        else:
            vals = np.minimum(1.0, ((tab - p) ** 2).sum(axis=-1) / self.scale2_[b][:, None])
        onehot = self._eye[b]  # (n, n_bins): a matrix product sums the samples per bin (no np.add.at)
        cnt = onehot.sum(axis=0)
        has = cnt > 0
        S = self._state
        S[has] = self.discount_[has, None] * S[has] + (onehot.T @ vals)[has] / cnt[has, None]

    def _store(self, t: int, frame: np.ndarray) -> None:
        """Tick t is a shadow anchor: keep the candidates' states now (they move on at the next tick); the
        table is built by ``_fill``."""
        r = (t // self.shadow_every_) % len(self._anchor)
        self._anchor[r] = t
        slope = np.zeros((1, N_TARGETS))
        kx: list = []
        for c in self.candidates_:
            if isinstance(c, LinearExtrapolation):
                slope = c.slope[None]
            kx.append(c.posterior[None] if isinstance(c, KalmanFilter) else None)
        P, V = frame[SCHEMA.psm_position][None].copy(), frame[SCHEMA.psm_velocity][None].copy()
        self._pending, self._pending_state = r, (P, V, slope, kx)

