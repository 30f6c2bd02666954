"""neuralforecast's models (Informer, NHITS, PatchTST, TiDE, TSMixer) as tipcast peers.

What a user of neuralforecast would do: one global univariate model over every (trial, axis) series of
the training users' recordings (the 6 PSM coordinates, in mm), ``NeuralForecast(models=[M(h=H,
input_size=L, loss=MSE(), scaler_type=self.scaler_type, ...)], freq=1).fit(df)``, each model's own default
architecture and learning rate, the budget of tipcast's default training (``max_steps`` 800 optimisation
steps of 64 windows) and no tuning. The recordings are whole (the truth): a forecaster is trained on
recorded trajectories; the packet loss only enters at inference (``tipcast.peers.forecast``: how a
window's own gaps are filled). No early stopping: ``fit`` sees the training users only; the one
choice made after it, the window's gap fill, is made on validation user C by the runner.

Inference goes through the trained torch module directly (neuralforecast's ``predict`` wants a DataFrame
per call, far too slow per tick): the window is normalised by the model's own ``TemporalNorm`` exactly as
its ``_normalization`` does (masked statistics of the input part), run through ``forward`` and the loss's
``domain_map``, and de-normalised with the same shift and scale. A test checks the numbers equal
``NeuralForecast.predict`` on the same window.
"""

from __future__ import annotations

import logging
import os
import time
import warnings
from typing import Any

import numpy as np
import torch

from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream
from tipcast.peers.forecast import FILLS, ForecastPeer

#: registry name -> neuralforecast model class name
MODELS = {"peer-informer": "Informer", "peer-nhits": "NHITS", "peer-patchtst": "PatchTST",
          "peer-tide": "TiDE", "peer-tsmixer": "TSMixerx"}
MM = 1000.0  # the series are in mm (the scaler's eps is then negligible)


def _quiet() -> None:
    """neuralforecast / Lightning print a banner and progress per fit; the runner's output stays readable."""
    for name in ("pytorch_lightning", "lightning", "lightning.pytorch", "lightning_fabric", "neuralforecast"):
        logging.getLogger(name).setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", module="pytorch_lightning|lightning|neuralforecast")


def training_frame(trials: list) -> Any:
    """The long DataFrame neuralforecast fits on: one series per (trial, axis), ds = frame index, y in mm."""
    import pandas as pd

    parts = []
    for tr in trials:
        pos = tr.frames[:, SCHEMA.psm_position] * MM
        for a in range(pos.shape[1]):
            parts.append(pd.DataFrame({"unique_id": f"{tr.name}:{a}", "ds": np.arange(len(pos)),
                                       "y": pos[:, a]}))
    return pd.concat(parts, ignore_index=True)


class NFPeer(ForecastPeer):
    """``NFPeer("NHITS")``: a neuralforecast model as a causal estimator (module docstrings)."""

    name = "peer-nf"

    def __init__(self, model: str = "NHITS", input_size: int = 48, horizon: int = 32, max_steps: int = 800,
                 windows_batch_size: int = 64, seed: int = 0, num_threads: int = 1, fill: str = "anchor",
                 scaler_type: str = "standard", name: str | None = None) -> None:
        if model not in MODELS.values():
            raise ValueError(f"model must be one of {', '.join(MODELS.values())}, got {model!r}")
        if fill not in FILLS:
            raise ValueError(f"fill must be one of {', '.join(FILLS)}, got {fill!r}")
        if min(input_size, horizon, max_steps, windows_batch_size, num_threads) < 1:
            raise ValueError("input_size, horizon, max_steps, windows_batch_size, num_threads must be >= 1")
        self.model = model
        self.input_size = input_size
        self.horizon = horizon
        self.max_steps = max_steps
        self.windows_batch_size = windows_batch_size
        self.seed = seed
        self.num_threads = num_threads
        self.fill = fill
        self.scaler_type = scaler_type  # per-window TemporalNorm ("identity": the models' own default)
        self.name = name or {v: k for k, v in MODELS.items()}[model]

    def build(self) -> Any:
        """The unfitted neuralforecast model (its defaults but horizon, window, loss, scaler, budget)."""
        import neuralforecast.models as nfm
        from neuralforecast.losses.pytorch import MSE

        kw: dict[str, Any] = {}
        if self.model == "TSMixerx":
            kw["n_series"] = 1
        return getattr(nfm, self.model)(
            h=self.horizon, input_size=self.input_size, loss=MSE(), scaler_type=self.scaler_type,
            # 8 series a step: neuralforecast builds every window of a step's series before it samples the
            # 64 it trains on, which costs more than the step itself on one thread (32: ~4x slower)
            max_steps=self.max_steps, batch_size=8, windows_batch_size=self.windows_batch_size,
            inference_windows_batch_size=1024, random_seed=self.seed, accelerator="cpu", devices=1,
            enable_progress_bar=False, logger=False, enable_checkpointing=False, enable_model_summary=False,
            **kw)

    def _fit(self, streams: list[ReceivedStream]) -> dict[str, Any]:
        from neuralforecast import NeuralForecast

        _quiet()
        os.environ.setdefault("OMP_NUM_THREADS", str(self.num_threads))
        torch.set_num_threads(self.num_threads)
        trials = list({s.trial.name: s.trial for s in streams}.values())
        nf = NeuralForecast(models=[self.build()], freq=1)
        t0 = time.perf_counter()
        nf.fit(training_frame(trials))
        net = nf.models[0]
        net.eval()
        return {"net_": net, "fit_seconds_": time.perf_counter() - t0, "train_trials_": len(trials),
                "nf_": nf}

    def _fitted_params(self) -> dict[str, Any]:
        return {"model": self.model, "fill": self.fill, "scaler_type": self.scaler_type,
                "max_steps": self.max_steps,
                "fit_seconds": round(self.fit_seconds_, 1), "train_trials": self.train_trials_}

    def _forecast_windows(self, values: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(n, L, 6) metres + (n, L) mask -> (n, H, 6) metres: each axis a univariate window."""
        n, L, A = values.shape
        y = np.transpose(values, (0, 2, 1)).reshape(n * A, L) * MM
        m = np.repeat(mask, A, axis=0)
        out = np.empty((n * A, self.horizon))
        if torch.get_num_threads() != self.num_threads:
            torch.set_num_threads(self.num_threads)
        # chunks: Informer's ProbSparse attention expands [B, heads, L, L, E] tensors (slow past a few 100)
        step = 256 if self.model == "Informer" else 4096
        for i in range(0, n * A, step):
            # Informer samples its ProbSparse keys with torch.randint at inference too: a fixed seed per call
            # makes a forecast independent of the batch it is in (the step loop equals ``estimate``) and
            # leaves the caller's RNG as it was
            with torch.random.fork_rng():
                torch.manual_seed(self.seed)
                out[i:i + step] = self._forward(y[i:i + step], m[i:i + step])
        return np.transpose(out.reshape(n, A, self.horizon), (0, 2, 1)) / MM

    def _forward(self, y: np.ndarray, m: np.ndarray) -> np.ndarray:
        """neuralforecast's own predict path (normalise, forward, domain_map, de-normalise) on raw windows."""
        net, B, L, H = self.net_, len(y), self.input_size, self.horizon
        temporal = torch.zeros(B, L + H, 1, dtype=torch.float32)
        temporal[:, :L, 0] = torch.from_numpy(y).float()
        tmask = torch.zeros(B, L + H, 1, dtype=torch.float32)
        tmask[:, :L, 0] = torch.from_numpy(m).float()
        with torch.inference_mode():
            z = net.scaler.transform(x=temporal, mask=tmask)
            batch = {"insample_y": z[:, :L], "insample_mask": tmask[:, :L], "futr_exog": None,
                     "hist_exog": None, "stat_exog": None}
            out = net.loss.domain_map(net(batch))  # [B, H, 1]
            out = net.scaler.inverse_transform(z=out, x_scale=net.scaler.x_scale[:, :, [0]],
                                               x_shift=net.scaler.x_shift[:, :, [0]])
        return out.reshape(B, H).double().numpy()
