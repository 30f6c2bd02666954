"""Export a trained neural estimator's model to TorchScript or ONNX, and run it back behind the same API.

A checkpoint (``tipcast train`` run dir or ``.pt``) is rebuilt with ``NeuralEstimator.from_checkpoint``;
its model takes ``(x_enc [B, L, c_in], x_dec [B, L_label + H, c_in], err_enc [B, L, 6])`` float32 and
returns ``[B, H, 6]``. Exports keep the batch axis dynamic, so the same file serves the live loop (batch 1,
one forward per received packet) and the batched offline ``estimate``.

``OrtModel`` wraps an ONNX Runtime session as an ``nn.Module`` with the eager model's call signature:
``NeuralEstimator`` (and the trainer's ``predict_source``) run it unchanged, in place of the torch module.
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from tipcast.estimators.combined import CombinedEstimator
from tipcast.estimators.neural import NeuralEstimator
from tipcast.io import atomic_path
from tipcast.neural.features import FeatureConfig

BACKENDS = ("eager", "torchscript", "onnx")
FORMATS = ("onnx", "torchscript")
INPUT_NAMES = ("x_enc", "x_dec", "err_enc")
ONNX_OPSET = 17


def example_inputs(cfg: FeatureConfig, batch: int = 1, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Random model inputs of the right shapes (random, not zeros: parity on zeros proves little)."""
    g = torch.Generator().manual_seed(seed)
    L, c = cfg.seq_len, cfg.c_in
    return (torch.randn(batch, L, c, generator=g), torch.randn(batch, cfg.dec_len, c, generator=g),
            torch.randn(batch, L, 6, generator=g))


def export_model(model: nn.Module, cfg: FeatureConfig, fmt: str, out: Path | str) -> Path:
    """Write ``model`` as ``fmt`` ("onnx" or "torchscript") to ``out`` atomically; return the path."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; expected one of {FORMATS}")
    out = Path(out)
    model = model.eval()
    inputs = example_inputs(cfg, batch=2)
    with atomic_path(out) as tmp, torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer warnings about Python ints: shapes are fixed per model
        if fmt == "torchscript":
            torch.jit.save(torch.jit.trace(model, inputs), str(tmp))
        else:
            # The TorchScript-based exporter (dynamo=False): the dynamo one needs onnxscript, which this
            # project does not ship, and the model's tests prove this path (tests/models).
            torch.onnx.export(model, inputs, str(tmp), opset_version=ONNX_OPSET, dynamo=False,
                              input_names=list(INPUT_NAMES), output_names=["delta"],
                              dynamic_axes={n: {0: "batch"} for n in (*INPUT_NAMES, "delta")})
    return out


class OrtModel(nn.Module):
    """An ONNX Runtime session behind the torch model's call: ``model(x_enc, x_dec, err_enc) -> Tensor``."""

    def __init__(self, path: Path | str, threads: int = 1) -> None:
        super().__init__()
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        self.session = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
        # An input the graph does not use (err_enc when the position-aware term is off) is pruned on export.
        self._names = [i.name for i in self.session.get_inputs()]
        self._output = self.session.get_outputs()[0].name

    def forward(self, x_enc: torch.Tensor, x_dec: torch.Tensor, err_enc: torch.Tensor | None = None
                ) -> torch.Tensor:
        given = {"x_enc": x_enc, "x_dec": x_dec, "err_enc": err_enc}
        feed = {n: np.ascontiguousarray(given[n].numpy(), dtype=np.float32) for n in self._names}
        (y,) = self.session.run([self._output], feed)
        return torch.from_numpy(y)


def load_backend(fmt: str, path: Path | str, threads: int = 1) -> nn.Module:
    """An exported file as a callable module: TorchScript via ``torch.jit.load``, ONNX via ``OrtModel``."""
    if fmt == "torchscript":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # torch 2.13 nudges to torch.export
            return torch.jit.load(str(path), map_location="cpu").eval()
    if fmt == "onnx":
        return OrtModel(path, threads=threads)
    raise ValueError(f"unknown export format {fmt!r}; expected one of {FORMATS}")


def parity(reference: nn.Module, exported: nn.Module, cfg: FeatureConfig, batches: tuple[int, ...] = (1, 4),
           seed: int = 1) -> float:
    """Max |exported - reference| over fresh random inputs (other values than the export's own)."""
    worst = 0.0
    with torch.inference_mode():
        for i, b in enumerate(batches):
            x = example_inputs(cfg, batch=b, seed=seed + i)
            worst = max(worst, float((exported(*x) - reference(*x)).abs().max()))
    return worst


def export_checkpoint(checkpoint: Path | str, fmt: str, out: Path | str, threads: int = 1) -> dict:
    """Export a checkpoint's model to ``out``; check it against the eager model; return a small report."""
    est = NeuralEstimator.from_checkpoint(checkpoint)
    path = export_model(est.model, est.feature_config, fmt, out)
    diff = parity(est.model, load_backend(fmt, path, threads), est.feature_config)
    return {"checkpoint": str(checkpoint), "format": fmt, "out": str(path), "bytes": path.stat().st_size,
            "max_abs_diff": diff, "model": est.name}


def load_neural_estimator(checkpoint: Path | str, backend: str = "eager",
                          model_file: Path | str | None = None, threads: int = 1) -> NeuralEstimator:
    """The checkpoint's ``NeuralEstimator`` running on ``backend`` (eager torch, TorchScript or ONNX Runtime).

    For an exported backend, ``model_file`` is the exported file; without one the model is exported to a
    temporary file first (removed once loaded).
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
    est = NeuralEstimator.from_checkpoint(checkpoint, num_threads=threads)
    if backend == "eager":
        return est
    if model_file is None:
        return with_backend(est, backend, threads)
    return est.with_model(load_backend(backend, model_file, threads), name=f"{est.name}[{backend}]")


def with_backend(est: NeuralEstimator | CombinedEstimator, backend: str, threads: int = 1
                 ) -> NeuralEstimator | CombinedEstimator:
    """A copy of ``est`` whose model runs on ``backend`` (exported through a temporary file).

    ``NeuralEstimator.with_model`` makes the copy, so every other field (the projection, the batch size, the
    beyond-horizon rule, the learnt mean position, ...) is the estimator's own; only the model, the thread
    count and the name change. A fitted ``CombinedEstimator``: the same for its neural candidate
    (``CombinedEstimator.with_model``), its weights' settings and classical candidates kept.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
    if isinstance(est, CombinedEstimator):
        if not isinstance(est.candidates_[0], NeuralEstimator):
            raise ValueError("with_backend: this combination has no neural candidate")
        inner = with_backend(est.candidates_[0], backend, threads)
        assert isinstance(inner, NeuralEstimator)
        return est.with_model(inner.model, num_threads=threads, name=inner.name)
    model = est.model
    if backend != "eager":
        with tempfile.TemporaryDirectory() as tmp:
            path = export_model(est.model, est.feature_config, backend, Path(tmp) / f"model.{backend}")
            model = load_backend(backend, path, threads)
    return est.with_model(model, num_threads=threads, name=f"{est.name}[{backend}]")


__all__ = ["BACKENDS", "FORMATS", "OrtModel", "example_inputs", "export_checkpoint", "export_model",
           "load_backend", "load_neural_estimator", "parity", "with_backend"]
