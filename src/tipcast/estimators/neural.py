"""A neural network behind the causal estimator interface: forecast at every received packet.

At a received tick s the model sees the last L ticks (a preallocated ring buffer of per-tick rows, see
``tipcast.neural.features``) and forecasts ticks s+1..s+H in one forward pass, as a correction on top of
the damped-velocity prior. The estimate is:

- received tick: the received position (the packet carries it);
- k-th lost tick after s, k <= H: forecast k;
- k > H: the prior at k plus the correction the model gave for step H, times a factor w(k) that says how
  long that correction is trusted (``beyond_horizon``): ``"hold"`` w = 1 (the forecast continues smoothly
  instead of jumping back to the bare prior, but a stale correction is carried for ever), ``"prior"`` w = 0
  (the bare damped-velocity prior: the classical estimator), ``"decay"`` w = exp(−(k − H)/``beyond_tau``)
  (continuous at k = H, and the classical estimator again a few τ past the horizon: on the longest
  bursts the correction of step H is mostly stale, BENCHMARKS.md "Long bursts");
- before the first packet: the training mean (not scored).

``step`` is the reference (what a live loop runs: one forward per received packet, O(1) on lost ticks);
the forward is deferred off the critical path: a received tick only stores its window (its estimate is the
packet itself), ``prepare`` runs the pending forecast between ticks, and a lost tick that finds it still
pending runs it then (lazily), so the numbers never depend on whether ``prepare`` was called;
``estimate`` computes the same numbers for a whole stream with a few batched forward passes, running the
model only at received ticks followed by a loss (the only forecasts ever used). Tests check both agree.

Construction: the trained network (model, feature schema and statistics, prior, projection) is what
training produces and a checkpoint stores: a ``TrainedNetwork``. It is a constructor parameter
(``network``), as a pre-trained component is in scikit-learn, because ``fit`` cannot produce it: so
``sklearn.base.clone`` gives an unfitted copy that runs the same network once fitted. The other parameters
are the running ones (beyond-horizon rule, threads, batch size, name). ``from_checkpoint(path)`` or
``from_parts(network)`` give a ready estimator (their mean position is the origin until ``fit``),
``with_model(model)`` a copy that runs another model (an exported backend) with every other field kept.
Fitted attributes: ``mean_position_`` and ``gate_`` (``fit``, or set by ``from_parts``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from tipcast.estimators.base import N_TARGETS, Estimator, NotFittedError
from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream, last_received_index
from tipcast.neural.checkpoint import build_with_weights, load_checkpoint
from tipcast.neural.error_head import ErrorHead, WithErrorHead, output_scales
from tipcast.neural.features import ROW, FeatureConfig, FeatureStats, assemble, step_row
from tipcast.neural.forecast import predict_source, split_output
from tipcast.neural.models import build_model
from tipcast.neural.prior import DampedPrior
from tipcast.neural.projection import make_projection, project_forecast_np
from tipcast.neural.windows import INFERENCE_BATCH, build_source

#: the linear stage's parameters as a checkpoint written before each existed was trained with
STAGE_OFF = {"linear_ticks": 0, "linear_far": [], "linear_gate": 0}

#: what the estimate does past the horizon H (see the module docstring)
BEYOND_RULES = ("hold", "prior", "decay")


@dataclass(frozen=True)
class TrainedNetwork:
    """Everything training fixes and a checkpoint stores, that the estimator runs."""

    model: nn.Module  # (x_enc, x_dec, err_enc) -> [B, H, 6] correction on the prior, in target-scale units
    feature_config: FeatureConfig
    stats: FeatureStats
    prior: DampedPrior
    # optional constraint projection of every forecast (as trained with TrainConfig.projection)
    projection: dict[str, list[float]] | None = None
    # whether the model's output carries an error head's log s after the correction ([B, H, 6 + 2];
    # ``tipcast.neural.error_head``): the error bound's second difficulty score
    error_head: bool = False


class NeuralEstimator(Estimator):
    """``NeuralEstimator.from_checkpoint(run_dir)`` or ``NeuralEstimator.from_parts(TrainedNetwork(...))``."""

    name = "neural"

    def __init__(self, network: TrainedNetwork | None = None, beyond_horizon: str = "hold",
                 beyond_tau: float = 16.0, num_threads: int = 1, batch_size: int = INFERENCE_BATCH,
                 name: str = "neural") -> None:
        if beyond_horizon not in BEYOND_RULES:
            raise ValueError(f"beyond_horizon must be one of {', '.join(map(repr, BEYOND_RULES))}, got "
                             f"{beyond_horizon!r}")
        if not (isinstance(beyond_tau, int | float) and math.isfinite(beyond_tau) and beyond_tau > 0):
            raise ValueError(f"beyond_tau must be a finite number of frames > 0, got {beyond_tau!r}")
        if num_threads < 1 or batch_size < 1:
            raise ValueError(f"num_threads and batch_size must be >= 1, got {num_threads}, {batch_size}")
        self.network = network
        self.beyond_horizon = beyond_horizon
        self.beyond_tau = beyond_tau
        self.num_threads = num_threads
        self.batch_size = batch_size
        self.name = name  # the model's name in tables (``from_checkpoint``: the checkpoint's model)

    # -- construction -------------------------------------------------------------------------------------
    @classmethod
    def from_parts(cls, network: TrainedNetwork, mean_position: np.ndarray | None = None, /,
                   **params: Any) -> NeuralEstimator:
        """An estimator running ``network``, ready to estimate. ``mean_position`` is the output before the
        first packet (never scored); a checkpoint stores none, so it starts at the origin (what this code
        always did) until ``fit`` learns it from training streams. ``params``: the other constructor
        parameters (a ``network`` among them, e.g. from another estimator's ``get_params``, is replaced)."""
        est = cls(**{**params, "network": network})
        est.mean_position_ = np.zeros(N_TARGETS) if mean_position is None else np.array(mean_position, float)
        est._bind()
        est.reset()
        return est

    @classmethod
    def from_checkpoint(cls, path: Path | str, **params: Any) -> NeuralEstimator:
        """Rebuild from a run directory (its ``best.pt``) or a checkpoint file; weights_only loading.
        ``params`` are the constructor's (``name`` defaults to the checkpoint's model name)."""
        ck = load_checkpoint(path)
        fcfg = FeatureConfig.from_checkpoint_dict(ck["config"].get("features"), source=str(path))
        # checkpoints from before the linear stage (or its options) existed have no such key: they were
        # trained without one. Built on the meta device first: weights unlike the file's refused unallocated
        arch = {**STAGE_OFF, **ck["model_params"]}
        model = build_with_weights(lambda: build_model(ck["model_name"], fcfg, arch, source=str(path)),
                                   ck["model_state"], path)
        head = ck.get("error_head")  # absent in checkpoints written before the head existed
        if head is not None:
            model = WithErrorHead(model, ErrorHead.from_dict(head, source=str(path)))
        network = TrainedNetwork(model=model, feature_config=fcfg, stats=FeatureStats.from_dict(ck["stats"]),
                                 prior=DampedPrior.from_dict(ck["prior"]), projection=ck.get("projection"),
                                 error_head=head is not None)
        return cls.from_parts(network, **{"name": ck["model_name"], **params})

    def with_model(self, model: nn.Module, **params: Any) -> NeuralEstimator:
        """A copy that runs ``model`` (e.g. the same network exported to ONNX) with every other field of this
        one: the constructor's parameters (``params`` override some), the rest of the trained network (its
        projection included), the learnt mean position and the plausibility gate."""
        self._check_fitted("with_model")
        copy = type(self).from_parts(replace(self.network_, model=model), self.mean_position_.copy(),
                                     **{**self.get_params(deep=False), **params})
        return copy.set_gate(self.__dict__.get("gate_"))  # guarded as this one is (or not at all)

    def _bind(self) -> None:
        """State derived from ``network_``: the arrays the step loop reads and its preallocated buffers."""
        net = self.network_
        net.model.eval()
        self._proj = make_projection(net.projection)
        self._st = net.stats.arrays()
        self._scale = self._st["target_scale"]  # (H, 6)
        L, H = net.feature_config.seq_len, net.feature_config.horizon
        # preallocated state for ``step``: ring of per-tick rows, gather index per head position, forecast
        self._ring = np.zeros((L, ROW))
        self._order = (np.arange(L)[:, None] + np.arange(L)[None, :]) % L  # _order[h] = oldest..newest
        self._win = np.zeros((1, L, ROW))
        self._fc = np.zeros((H, N_TARGETS))
        self._s = np.full((H, 2), np.nan)  # the error head's s (metres) per step and arm, at the anchor
        self._basis_h = net.prior.basis(np.arange(1, H + 1))

    # Shortcuts into the trained network (read-only; change it with ``with_model`` / ``from_parts``).
    @property
    def network_(self) -> TrainedNetwork:
        """The trained network, checked (the ``network`` parameter; NotFittedError when there is none)."""
        if self.network is None:
            self._check_fitted("reading .network_")
        return self.network

    @property
    def model(self) -> nn.Module:
        return self.network_.model

    @property
    def feature_config(self) -> FeatureConfig:
        return self.network_.feature_config

    @property
    def stats(self) -> FeatureStats:
        return self.network_.stats

    @property
    def prior(self) -> DampedPrior:
        return self.network_.prior

    @property
    def projection(self) -> dict[str, list[float]] | None:
        return self.network_.projection

    @property
    def projector(self) -> Any:
        """The constraint projection every forecast goes through (``make_projection``), or None."""
        self._check_fitted("reading .projector")
        return self._proj

    def _check_fitted(self, what: str) -> None:
        if self.__dict__.get("network") is None:
            raise NotFittedError("NeuralEstimator has no trained network: build it with NeuralEstimator."
                                 f"from_checkpoint(path) or .from_parts(network) before {what}")
        super()._check_fitted(what)

    def fit(self, streams: Sequence[ReceivedStream]) -> NeuralEstimator:
        """The network is trained by ``tipcast.training.train`` (and given as ``network``); ``fit`` learns
        only the mean position used before the first packet and the plausibility gate, from the training
        streams."""
        if self.__dict__.get("network") is None:
            self._check_fitted("fit")
        self._bind()
        return super().fit(streams)

    def _fitted_params(self) -> dict[str, float]:
        return {"gain": self.prior.gain, "tau": self.prior.tau}

    # -- reference: one tick at a time -------------------------------------------------------------------
    def _reset(self) -> None:
        self._ring[:] = 0.0  # all-zero rows = padding before the stream starts
        self._head = 0  # next slot to write = the oldest row
        self._state = {"p": None, "v": None, "k": 0, "t": 0}
        self._fc[:] = 0.0
        self._s[:] = np.nan
        self._pending = False  # a received tick's window in ``_win`` whose forecast is not computed yet
        # a received tick's (frame, features) whose feature row is not written yet (``_catch_up``)
        self._pending_row: tuple[np.ndarray, np.ndarray] | None = None
        self.forwards = 0  # forward passes since the last reset (tests / benchmarks count them)

    def _forecast(self, x_enc: np.ndarray, x_dec: np.ndarray, err: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray | None]:
        """(correction in metres [B, H, 6], the error head's output [B, H, 2] or None)."""
        if torch.get_num_threads() != self.num_threads:
            torch.set_num_threads(self.num_threads)
        self.forwards += 1
        with torch.inference_mode():
            out = self.model(torch.from_numpy(x_enc), torch.from_numpy(x_dec), torch.from_numpy(err))
        delta, log_s = split_output(out.double().numpy())
        return delta * self._scale, log_s

    def _step(self, frame: np.ndarray | None, features: np.ndarray | None) -> np.ndarray:
        self._catch_up()
        net = np.zeros(3) if features is None else features
        if frame is not None:
            # The estimate of a received tick is its packet; its feature row, its window and the forecast
            # are needed only from the next tick on, so ``prepare`` (or the next tick) computes them. The
            # features are copied: a caller may reuse its buffer.
            self._pending_row = (frame, np.array(net, float))
            return frame[SCHEMA.psm_position].copy()
        step_row(frame, net, self._state, self.prior, self._st, self._ring[self._head])
        self._head = (self._head + 1) % len(self._ring)
        st = self._state
        if st["p"] is None:
            return self.mean_position_.copy()
        self.prepare()  # no-op when ``prepare`` already ran after the anchor's tick
        return self._lookup(st["k"], st["p"], st["v"], self._fc)

    def _catch_up(self) -> None:
        """Write the last received tick's feature row and keep its window (the forecast's input)."""
        if self._pending_row is None:
            return
        frame, net = self._pending_row
        self._pending_row = None
        step_row(frame, net, self._state, self.prior, self._st, self._ring[self._head])
        self._head = (self._head + 1) % len(self._ring)
        np.take(self._ring, self._order[self._head], axis=0, out=self._win[0])
        self._pending = True

    def prepare(self) -> None:
        """Run the pending forecast now (the window of the last received tick, anchored at its packet).

        Meant for the gap between ticks, after tick s's estimate was emitted: the next tick, if lost, is then
        a table lookup. Skipping it changes no number (a lost tick runs a pending forecast itself), only when
        the forward pass is paid. A no-op when nothing is pending.
        """
        if self.__dict__.get("_pending_row") is not None:
            self._catch_up()
        if not self.__dict__.get("_pending"):  # also before any tick (or on an unfitted estimator)
            return
        self._pending = False
        # p, v are still the anchor's: only a received tick changes them, and it would replace the window.
        p, v = self._state["p"], self._state["v"]
        x_enc, x_dec, err = assemble(self._win, self.feature_config)
        corr, log_s = self._forecast(x_enc, x_dec, err)
        self._fc[:] = p + self._basis_h[:, None] * v + corr[0]
        if log_s is not None:
            self._s[:] = output_scales(log_s[0])
        if self._proj is not None:
            self._fc[:] = project_forecast_np(self._proj, self._fc[None], p[None])[0]

    def anchor_forecast(self) -> np.ndarray:
        """(H, 6) a copy of the forecast from the last received packet (running it first if pending, as
        ``prepare`` does): what ``combined`` keeps at its shadow anchors."""
        self._check_fitted("anchor_forecast")
        self.prepare()
        return self._fc.copy()

    def peek_lost(self) -> np.ndarray:
        """The estimate ``step(None)`` would return now, without consuming the tick: a lookup in the
        pending forecast (running it first if a received tick left it pending — ``prepare``, which changes
        no number), no copy of the state."""
        self._check_fitted("peek_lost")
        self.prepare()
        st = self._state
        if st["p"] is None:
            return self.mean_position_.copy()
        return self._lookup(st["k"] + 1, st["p"], st["v"], self._fc)

    def _lost_table(self, horizon: int) -> np.ndarray:
        """The pending forecast at k+1..k+horizon (and the beyond-horizon rule past H), one lookup each."""
        self.prepare()
        st = self._state
        if st["p"] is None:
            return np.repeat(self.mean_position_[None], horizon, axis=0)
        p, v, fc = st["p"], st["v"], self._fc
        H = len(fc)
        k = st["k"] + np.arange(1, horizon + 1)
        out = np.empty((horizon, N_TARGETS))
        within = k <= H
        out[within] = fc[k[within] - 1]
        far = k[~within]
        if len(far):  # ``_lookup``'s rule past H, for all the far k at once (the same float expressions)
            out[~within] = p + self.prior.basis(far)[:, None] * v
            w = self.beyond_weight(far)
            if w is not None:
                out[~within] += w[:, None] * (fc[H - 1] - (p + self._basis_h[H - 1] * v))
        return out

    def beyond_weight(self, k: np.ndarray) -> np.ndarray | None:
        """w(k) for steps k > H: the share of the step-H correction kept there (``beyond_horizon``), or
        None for ``"prior"`` (nothing kept: the estimate is the bare prior). The step path, the batched
        estimate and the combination's shadow tables all read it, so they cannot drift apart."""
        if self.beyond_horizon == "prior":
            return None
        k = np.asarray(k)
        if self.beyond_horizon == "hold":
            return np.ones(k.shape)
        return np.exp(-(k - self.feature_config.horizon) / float(self.beyond_tau))

    def _lookup(self, k: int, p: np.ndarray, v: np.ndarray, fc: np.ndarray) -> np.ndarray:
        H = len(fc)
        if k <= H:
            return fc[k - 1].copy()
        out = p + self.prior.basis(np.array(k)) * v
        w = self.beyond_weight(np.array(k))
        if w is not None:
            out = out + w * (fc[H - 1] - (p + self._basis_h[H - 1] * v))
        return out

    # -- the same numbers for a whole stream, batched ----------------------------------------------------
    def forecasts(self, stream: ReceivedStream) -> tuple[np.ndarray, np.ndarray]:
        """(anchor ticks s, forecasts (n, H, 6) in metres) at every received tick followed by a loss."""
        if torch.get_num_threads() != self.num_threads:
            torch.set_num_threads(self.num_threads)
        src = build_source([stream], self.prior, self.stats, self.feature_config, anchors="loss")
        fc, _ = predict_source(self.model, src, self.prior, self.stats, self.batch_size, proj=self._proj)
        return src.anchors - (self.feature_config.seq_len - 1), fc

    def forecasts_at(self, stream: ReceivedStream, at: np.ndarray) -> np.ndarray:
        """(len(at), H, 6) the forecasts from received ticks ``at``, in one batched pass (the numbers
        ``anchor_forecast`` gives after stepping to each)."""
        src = build_source([stream], self.prior, self.stats, self.feature_config, anchors="all")
        keep = np.isin(src.anchors - (self.feature_config.seq_len - 1), at)
        src = replace(src, anchors=src.anchors[keep], stream_of=src.stream_of[keep],
                      group_of=src.group_of[keep])
        return predict_source(self.model, src, self.prior, self.stats, self.batch_size, proj=self._proj)[0]

    def _all_forecasts(self, stream: ReceivedStream) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(received ticks s, forecasts (n, H, 6), the error head's s (n, H, 2) or None) at every received
        tick, batched (one window per received tick, as the step path runs one forward per packet)."""
        src = build_source([stream], self.prior, self.stats, self.feature_config, anchors="all")
        if torch.get_num_threads() != self.num_threads:
            torch.set_num_threads(self.num_threads)
        fc, keep = predict_source(self.model, src, self.prior, self.stats, self.batch_size, proj=self._proj)
        head = keep.get("log_scale")
        s = src.anchors - (self.feature_config.seq_len - 1)
        return s, fc, None if head is None else output_scales(head)

    def _lost_tables_scales(self, stream: ReceivedStream, horizon: int, scales: bool
                            ) -> tuple[np.ndarray, np.ndarray | None]:
        """``lost_table`` after every received tick, and the error head's scales there, from one batched
        pass over the forecasts."""
        s, fc, sc = self._all_forecasts(stream)
        out = np.full((len(stream), horizon, N_TARGETS), np.nan)
        H = self.feature_config.horizon
        frames = stream.trial.frames
        p, v = frames[s][:, SCHEMA.psm_position], frames[s][:, SCHEMA.psm_velocity]
        n = min(H, horizon)
        out[s, :n] = fc[:, :n]
        if horizon > H:  # ``_lookup``'s rule past H
            far = np.arange(H + 1, horizon + 1)
            tail = p[:, None] + self.prior.basis(far)[None, :, None] * v[:, None]
            w = self.beyond_weight(far)
            if w is not None:
                corr = fc[:, H - 1] - (p + self._basis_h[H - 1] * v)
                tail = tail + w[None, :, None] * corr[:, None]
            out[s, H:] = tail
        return out, (self._scale_rows(len(stream), s, sc) if scales else None)

    def _scale_rows(self, T: int, s: np.ndarray, sc: np.ndarray | None) -> np.ndarray | None:
        if sc is None:
            return None
        out = np.full((T, self.feature_config.horizon, 2), np.nan)
        out[s] = sc
        return out

    def _error_scale_tables(self, stream: ReceivedStream) -> np.ndarray | None:
        if not self.network_.error_head:
            return None
        s, _, sc = self._all_forecasts(stream)
        return self._scale_rows(len(stream), s, sc)

    @property
    def error_head_steps(self) -> int:
        net = self.__dict__.get("network")
        return net.feature_config.horizon if net is not None and net.error_head else 0

    def _error_scales(self) -> np.ndarray | None:
        if not self.network_.error_head:
            return None
        self.prepare()
        return None if self._state["p"] is None else self._s.copy()

    def _estimate(self, stream: ReceivedStream) -> np.ndarray:
        received = stream.received
        frames = stream.trial.frames
        T = len(received)
        t = np.arange(T)
        last = last_received_index(received)
        out = np.empty((T, N_TARGETS))
        out[:] = self.mean_position_
        out[received] = frames[received][:, SCHEMA.psm_position]
        lost = (~received) & (last >= 0)
        if not lost.any():
            return out
        anchors, fc = self.forecasts(stream)
        H = self.feature_config.horizon
        s = last[lost]
        k = t[lost] - s
        n = np.searchsorted(anchors, s)  # every lost run starts right after an anchor
        p, v = frames[s][:, SCHEMA.psm_position], frames[s][:, SCHEMA.psm_velocity]
        within = k <= H
        est = np.empty((len(s), N_TARGETS))
        est[within] = fc[n[within], k[within] - 1]
        far = ~within
        if far.any():
            est[far] = p[far] + self.prior.basis(k[far])[:, None] * v[far]
            w = self.beyond_weight(k[far])
            if w is not None:
                corr = fc[n[far], H - 1] - (p[far] + self._basis_h[H - 1] * v[far])
                est[far] += w[:, None] * corr
        out[lost] = est
        return out
