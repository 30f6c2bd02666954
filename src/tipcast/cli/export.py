"""``tipcast export``: a checkpoint's model as ONNX or TorchScript, checked against PyTorch (thin layer)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import torch
import typer

from tipcast.cli.app import app
from tipcast.cli.options import bounded, one_of
from tipcast.neural.checkpoint import check_rate, load_checkpoint, trained_rate
from tipcast.runtime.export import FORMATS, export_checkpoint


@app.command("export")
def export_command(
    checkpoint: Annotated[Path, typer.Option(help="run dir (its best.pt) or checkpoint file of "
                                             "`tipcast train`")],
    format: Annotated[str, typer.Option("--format", help="onnx or torchscript")] = "onnx",  # noqa: A002
    out: Annotated[Path, typer.Option(help="file to write")] = Path("model.onnx"),
    # 1e-4 of the normalised correction (well under a micrometre): ONNX Runtime's float32 kernels differ from
    # PyTorch's by ~1e-5 on the trained 2-layer Informer (runs/kt_s0: 1.0e-5, which the earlier 1e-5 failed)
    tolerance: Annotated[float, typer.Option(min=0, help="max |exported - PyTorch| allowed")] = 1e-4,
    rate: Annotated[float | None, typer.Option(help="the rate (Hz) the exported model will run at: refused "
                                               "unless the checkpoint was trained at it")] = None,
) -> None:
    """Export a trained model as ONNX or TorchScript and check it against PyTorch on random inputs.

    Example: tipcast export --checkpoint runs/informer --format onnx --out informer.onnx
    """
    one_of(format, FORMATS, "--format", "format")
    bounded(tolerance, "--tolerance", 0, 1.0)
    trained_hz = trained_rate(load_checkpoint(checkpoint))  # a damaged checkpoint: one line, exit 2
    if rate is not None:
        check_rate(checkpoint, trained_hz, bounded(rate, "--rate", 0, 1e5, lo_open=True),
                   "export a checkpoint trained at that rate (tipcast train --rate)")
    torch.set_num_threads(1)
    report = export_checkpoint(checkpoint, format, out)
    typer.echo(f"wrote {report['out']} ({report['bytes']} bytes, {report['format']}, "
               f"model {report['model']}, trained at {trained_hz:g} Hz: feed it ticks at that rate); "
               f"max |exported - pytorch| = {report['max_abs_diff']:.2e}")
    if report["max_abs_diff"] > tolerance:
        typer.echo(f"parity FAILED: above {tolerance:g}", err=True)
        raise typer.Exit(code=1)
