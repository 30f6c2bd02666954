"""Deep baselines for the comparison with the Informer: RNN, LSTM, GRU, TCN, vanilla Transformer encoder.

All share the Informer's interface, ``model(x_enc, x_dec, err_enc=None) -> [B, H, c_out]``, with x_enc the L
encoder ticks and x_dec = label_len start tokens + H placeholders (only the placeholders' horizon features
— fsl, index, network — carry information the encoder lacks). The output is the correction on top of the
prior, so every output layer starts at zero: an untrained baseline *is* the damped-velocity prior, exactly
like the untrained Informer. err_enc is accepted and ignored (M_pos is the Informer's extension).
The sizes have no defaults here: they live in ``tipcast.models.params`` (one place, validated).

- RNN / LSTM / GRU: a stacked recurrent encoder over x_enc; its final hidden state plus a projection of
  each placeholder's features goes through a small MLP to the H outputs.
- TCN: residual blocks of dilated causal 1-d convolutions (Bai et al. 2018), dilations 1, 2, 4, ... until
  the receptive field covers L; the last tick's features feed the same head.
- Transformer: a pre-norm encoder over concat(x_enc, placeholders) with a causal mask and learned positions;
  the last H positions are read out.
"""

from __future__ import annotations

import torch
from torch import nn


def _zero(layer: nn.Linear) -> nn.Linear:
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


class HorizonHead(nn.Module):
    """Context vector [B, d] + placeholder features [B, H, c_in] -> [B, H, c_out] (zero-initialised out)."""

    def __init__(self, d_model: int, c_in: int, c_out: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.ph = nn.Linear(c_in, d_model)
        self.mlp = nn.Sequential(nn.GELU(), nn.Dropout(dropout), nn.Linear(d_model, d_model), nn.GELU())
        self.out = _zero(nn.Linear(d_model, c_out))

    def forward(self, ctx: torch.Tensor, placeholders: torch.Tensor) -> torch.Tensor:
        return self.out(self.mlp(ctx[:, None, :] + self.ph(placeholders)))


class RecurrentBaseline(nn.Module):
    """RNN (tanh), LSTM or GRU encoder + horizon head."""

    CELLS = {"rnn": nn.RNN, "lstm": nn.LSTM, "gru": nn.GRU}

    def __init__(self, cell: str, c_in: int, horizon: int, c_out: int = 6, *, d_model: int, n_layers: int,
                 dropout: float) -> None:
        super().__init__()
        if cell not in self.CELLS:
            raise ValueError(f"unknown cell {cell!r}; expected one of {tuple(self.CELLS)}")
        self.horizon = horizon
        self.rnn = self.CELLS[cell](c_in, d_model, num_layers=n_layers, batch_first=True,
                                    dropout=dropout if n_layers > 1 else 0.0)
        self.head = HorizonHead(d_model, c_in, c_out, dropout)

    def forward(self, x_enc: torch.Tensor, x_dec: torch.Tensor, err_enc: torch.Tensor | None = None
                ) -> torch.Tensor:
        out, _ = self.rnn(x_enc)
        return self.head(out[:, -1], x_dec[:, -self.horizon:])


class CausalConvBlock(nn.Module):
    """Two dilated causal convolutions with a residual connection (left padding only: no future leak)."""

    def __init__(self, d_model: int, kernel: int, dilation: int, dropout: float) -> None:
        super().__init__()
        self.pad = (kernel - 1) * dilation
        self.conv1 = nn.Conv1d(d_model, d_model, kernel, dilation=dilation)
        self.conv2 = nn.Conv1d(d_model, d_model, kernel, dilation=dilation)
        self.act = nn.GELU()
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # [B, d, L]
        y = self.drop(self.act(self.conv1(nn.functional.pad(x, (self.pad, 0)))))
        y = self.drop(self.act(self.conv2(nn.functional.pad(y, (self.pad, 0)))))
        return x + y


class TCNBaseline(nn.Module):
    """Temporal convolutional network over x_enc + horizon head."""

    def __init__(self, c_in: int, horizon: int, seq_len: int, c_out: int = 6, *, d_model: int, kernel: int,
                 dropout: float) -> None:
        super().__init__()
        self.horizon = horizon
        self.inp = nn.Conv1d(c_in, d_model, 1)
        blocks, dilation, field = [], 1, 1
        while field < seq_len:  # receptive field of the stack: 1 + 2(k-1)·Σ dilations
            blocks.append(CausalConvBlock(d_model, kernel, dilation, dropout))
            field += 2 * (kernel - 1) * dilation
            dilation *= 2
        self.blocks = nn.Sequential(*blocks)
        self.receptive_field = field
        self.head = HorizonHead(d_model, c_in, c_out, dropout)

    def forward(self, x_enc: torch.Tensor, x_dec: torch.Tensor, err_enc: torch.Tensor | None = None
                ) -> torch.Tensor:
        h = self.blocks(self.inp(x_enc.transpose(1, 2)))
        return self.head(h[:, :, -1], x_dec[:, -self.horizon:])


class TransformerBaseline(nn.Module):
    """Vanilla Transformer encoder over concat(x_enc, placeholders), causal mask, last H positions out."""

    def __init__(self, c_in: int, horizon: int, seq_len: int, c_out: int = 6, *, d_model: int, n_heads: int,
                 n_layers: int, d_ff: int, dropout: float) -> None:
        super().__init__()
        self.horizon = horizon
        n = seq_len + horizon
        self.inp = nn.Linear(c_in, d_model)
        self.pos = nn.Parameter(torch.randn(n, d_model) * 0.02)
        layer = nn.TransformerEncoderLayer(d_model, n_heads, d_ff, dropout, batch_first=True, norm_first=True,
                                           activation="gelu")
        self.encoder = nn.TransformerEncoder(layer, n_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d_model)
        self.out = _zero(nn.Linear(d_model, c_out))
        self.register_buffer("causal", nn.Transformer.generate_square_subsequent_mask(n), persistent=False)

    def forward(self, x_enc: torch.Tensor, x_dec: torch.Tensor, err_enc: torch.Tensor | None = None
                ) -> torch.Tensor:
        x = torch.cat([x_enc, x_dec[:, -self.horizon:]], dim=1)
        n = x.shape[1]
        h = self.inp(x) + self.pos[:n]
        h = self.encoder(h, mask=self.causal[:n, :n], is_causal=True)
        return self.out(self.norm(h[:, -self.horizon:]))


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
