"""The Informer (Zhou et al., AAAI 2021) as used by tipcast: forecast the next H ticks from the last L.

    cfg = InformerConfig(c_in=18)
    model = Informer(cfg)
    y = model(x_enc, x_dec, err_enc)
    # x_enc [B, L, c_in], x_dec [B, L_label + H, c_in], err_enc [B, L, err_dim] -> y [B, H, c_out]

x_dec is the last L_label ticks of x_enc (start tokens) followed by H placeholder tokens (see
notes/NEURAL.md). The output is a *correction* on top of a classical causal prior, in normalised units:
the final projection is zero-initialised, so an untrained model predicts "no correction", i.e. the prior.
"""

from __future__ import annotations

from typing import Any

import torch
from pydantic import Field
from torch import nn

from tipcast.models.informer.attention import AttentionLayer, FullAttention, ProbAttention
from tipcast.models.informer.decoder import Decoder, DecoderLayer
from tipcast.models.informer.embedding import DataEmbedding
from tipcast.models.informer.encoder import DistilLayer, Encoder, EncoderLayer
from tipcast.models.params import InformerArch, validated


class InformerConfig(InformerArch):
    """The architecture (defaults in ``tipcast.models.params.InformerArch``) plus the data's shape."""

    c_in: int = Field(18, ge=1)  # input channels per tick (positions, velocities, mask, fsl, index, network)
    c_out: int = Field(6, ge=1)  # output channels per horizon step (the 6 PSM tip coordinates)
    seq_len: int = Field(48, ge=1)  # L: encoder window
    label_len: int = Field(16, ge=0)  # L_label: start tokens of the decoder
    horizon: int = Field(32, ge=1)  # H: forecast steps (the last H decoder positions)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> InformerConfig:
        return validated(cls, d, "InformerConfig")


class Informer(nn.Module):
    """Encoder (ProbSparse or full self-attention + distilling) and generative decoder."""

    def __init__(self, cfg: InformerConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d, h = cfg.d_model, cfg.n_heads

        def self_attention(causal: bool) -> nn.Module:
            if cfg.attention == "prob":
                return ProbAttention(causal, cfg.factor, cfg.dropout, cfg.pos_aware_lambda, cfg.err_dim)
            return FullAttention(causal, cfg.dropout)

        self.enc_embedding = DataEmbedding(cfg.c_in, d, cfg.dropout, cfg.max_len, causal=False)
        self.dec_embedding = DataEmbedding(cfg.c_in, d, cfg.dropout, cfg.max_len, causal=True)
        self.encoder = Encoder(
            [
                EncoderLayer(AttentionLayer(self_attention(False), d, h), d, cfg.d_ff, cfg.dropout)
                for _ in range(cfg.e_layers)
            ],
            [DistilLayer(d) for _ in range(cfg.e_layers - 1)] if cfg.distil else None,
            norm=nn.LayerNorm(d),
        )
        self.decoder = Decoder(
            [
                DecoderLayer(
                    AttentionLayer(self_attention(True), d, h),
                    AttentionLayer(FullAttention(False, cfg.dropout), d, h),
                    d,
                    cfg.d_ff,
                    cfg.dropout,
                )
                for _ in range(cfg.d_layers)
            ],
            norm=nn.LayerNorm(d),
        )
        self.projection = nn.Linear(d, cfg.c_out)
        # zero init: the untrained model outputs "no correction", i.e. exactly the classical prior
        nn.init.zeros_(self.projection.weight)
        nn.init.zeros_(self.projection.bias)

    def forward(
        self, x_enc: torch.Tensor, x_dec: torch.Tensor, err_enc: torch.Tensor | None = None
    ) -> torch.Tensor:
        """x_enc [B, L, c_in], x_dec [B, L_dec ≥ H, c_in], err_enc [B, L, err_dim] -> [B, H, c_out].

        Any L ≥ 1 works (the config's seq_len / label_len describe the data, not a hard shape)."""
        return self.forward_with_latent(x_enc, x_dec, err_enc)[0]

    def encode(self, x_enc: torch.Tensor, err_enc: torch.Tensor | None = None) -> torch.Tensor:
        """The encoder output ẑ_enc [B, L', d_model] (L' = L halved per distilling layer): the latent the
        study's encoder loss L_enc aligns between a lossy window and the same window without loss."""
        return self.encoder(self.enc_embedding(x_enc), err_enc)

    def forward_with_latent(
        self, x_enc: torch.Tensor, x_dec: torch.Tensor, err_enc: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(forecast [B, H, c_out], encoder output [B, L', d_model]) from one pass: ``forward`` is its
        first element. The encoder runs before anything else draws random numbers (dropout, ProbSparse's
        key sample), so ``encode`` on another window under the same RNG state sees the same ones."""
        self._check_inputs(x_enc, x_dec, err_enc)
        memory = self.encode(x_enc, err_enc)
        out = self.decoder(self.dec_embedding(x_dec), memory)
        return self.projection(out[:, -self.cfg.horizon :]), memory

    def _check_inputs(self, x_enc: torch.Tensor, x_dec: torch.Tensor, err_enc: torch.Tensor | None) -> None:
        c_in = self.cfg.c_in
        if x_enc.dim() != 3 or x_enc.shape[-1] != c_in or x_enc.shape[1] < 1:
            raise ValueError(f"Informer: x_enc must be [B, L>=1, {c_in}], got {tuple(x_enc.shape)}")
        if x_dec.dim() != 3 or x_dec.shape[-1] != c_in or x_dec.shape[0] != x_enc.shape[0]:
            raise ValueError(f"Informer: x_dec must be [B, L_dec, {c_in}], got {tuple(x_dec.shape)}")
        if x_dec.shape[1] < self.cfg.horizon:
            raise ValueError(
                f"Informer: x_dec has {x_dec.shape[1]} tokens, fewer than the horizon {self.cfg.horizon}"
            )
        if err_enc is not None and tuple(err_enc.shape) != (*x_enc.shape[:2], self.cfg.err_dim):
            raise ValueError(
                f"Informer: err_enc must be [B, L, {self.cfg.err_dim}] = "
                f"{(*x_enc.shape[:2], self.cfg.err_dim)}, got {tuple(err_enc.shape)}"
            )
