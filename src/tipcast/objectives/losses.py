"""The training objective of the neural estimators, as an ``nn.Module`` with one switch per term.

    L = L_pos + α·E + γ·‖a‖² + β·Φ  (+ constraint penalties)                          mode = "full"
    L = L_dec + w_enc·L_enc          (+ constraint penalties)                          mode = "split"
        L_dec = L_pos + δ1·E,   L_enc = ‖ẑ_enc − z_clean‖² + γ1·‖a‖² + γ2·latency term

Inputs, per received packet s (one horizon forecast):
    pred, target [B, H, 6]  forecast and truth of ticks s+1..s+H (both arms' tool tips), in model units;
                            metres = units · scale + offset (scale/offset are forward arguments; 1 and 0
                            when the tensors are already metres)
    lost [B, H]             which horizon steps are scored (the ticks actually lost: the forecast is used)
    anchor [B, 6]           p_s, the last received position (step 0 of the finite differences), model units
    net [B, 3]              network features of the window: loss rate, latency (s), jitter (s)

Readings, stated because the study's formula leaves them open:
  * L_pos is the mean squared error over the scored steps (summed over the 6 coordinates, optional
    per-coordinate weights), in model units, so that the usual normalised targets give an O(1) loss.
  * E = λv‖v‖² + λω‖ω‖² and ‖a‖² use finite differences in metres and seconds (Δt = 1/30 s), with the
    anchor as step 0: v_k = (x_k − x_{k−1})/Δt, a_k = (v_k − v_{k−1})/Δt (a_1 needs the anchor's velocity,
    an optional argument; otherwise a starts at k = 2). The models estimate positions only, so ω is an
    optional input (angular velocity, rad/s, [B, H, 6]); without it the ω term must be off (λω = 0): asking
    for it raises.
  * Φ = η1·loss rate + η2·latency + η3·jitter is a property of the channel, a constant with respect to the
    parameters: added as a term it would have no gradient and change nothing. It is therefore read as a
    robustness WEIGHT: each sample's position error is weighted by (1 + β·Φ), so windows received under bad
    conditions count more. The normaliser stays the number of scored steps, so a worse channel gives a larger
    loss (it is not renormalised away).
  * The γ2 "latency penalty" of L_enc is read the same way: latency does not depend on the parameters, so
    the term is γ2 · mean_b(latency_b · ‖ẑ_b − z_clean_b‖²), i.e. windows with a higher latency must match
    the clean latent more closely.
  * Motion terms and penalties are averaged over the scored steps too: only those forecasts are ever used.
  * Constraint penalties are hinge² of the relative violation (see ``constraints``), so their weights are
    dimensionless. The energy budget Σ_k ‖v_k‖²·Δt ≤ E_max is per sample, over the scored steps, both arms.

How the trainer combines them: build ``TipcastObjective(ObjectiveConfig(...))`` once; per batch call
``total, terms = objective(pred, target, lost, anchor, net, scale=..., z_corrupt=..., z_clean=...)`` and
``total.backward()``; log ``terms``. In "split" mode the latents are needed when ``w_enc > 0``: z_corrupt is
the encoder output on the lossy window (with gradient), z_clean the encoder output on the same window without
loss, computed under ``torch.no_grad()`` (``encoder_loss`` detaches it anyway, so no gradient can reach it).
"""

from __future__ import annotations

from typing import Annotated, Literal

import torch
from pydantic import Field, model_validator
from torch import nn

from tipcast.kinematics.schema import DT
from tipcast.models.params import Params
from tipcast.objectives.constraints import box_penalty, hinge2, norm_penalty, step_penalty

NonNeg = Annotated[float, Field(ge=0)]
Positive = Annotated[float, Field(gt=0)]


class ObjectiveConfig(Params):
    """Every weight of the objective; a weight of 0 switches its term off (and skips computing it)."""

    mode: Literal["full", "split"] = "full"  # "full": L above; "split": L_dec + w_enc·L_enc
    dt: Positive = DT  # the tick period (s): JIGSAWS' 1/30 s unless the recording's rate is given
    coord_weights: tuple[NonNeg, ...] | None = None  # per-coordinate weights of L_pos (None: all 1)
    # motion regularisers (full mode): α·E + γ·‖a‖², E = λv‖v‖² + λω‖ω‖²
    alpha: NonNeg = 0.0
    lambda_v: NonNeg = 1.0
    lambda_omega: NonNeg = 0.0  # needs an ω input (the models predict positions only)
    gamma: NonNeg = 0.0
    # network robustness weighting of the position error: (1 + β·Φ), Φ = η1·loss + η2·latency + η3·jitter
    beta: NonNeg = 0.0
    eta_loss: NonNeg = 1.0
    eta_latency: NonNeg = 1.0  # per second
    eta_jitter: NonNeg = 1.0  # per second
    # constraint penalties (hinge² of the relative violation), SI units; set the limits from training data
    w_sync: NonNeg = 0.0
    eps_sync: Positive = 0.005  # m per tick, per coordinate
    w_box: NonNeg = 0.0
    box_lo: tuple[float, ...] | None = None  # m, e.g. WorkspaceBox.from_positions(train).lo
    box_hi: tuple[float, ...] | None = None
    w_vmax: NonNeg = 0.0
    v_max: Positive = 0.3  # m/s per arm
    w_amax: NonNeg = 0.0
    a_max: Positive = 5.0  # m/s² per arm
    w_energy: NonNeg = 0.0
    e_max: Positive = 1e-3  # m²/s: Σ_k ‖v_k‖² Δt over the scored horizon
    # split mode: L_dec = L_pos + δ1·E, L_enc = align + γ1‖a‖² + γ2·latency-weighted align
    delta1: NonNeg = 0.0
    w_enc: NonNeg = 0.0
    gamma1: NonNeg = 0.0
    gamma2: NonNeg = 0.0

    @model_validator(mode="after")
    def _box_given(self) -> ObjectiveConfig:
        if self.w_box > 0 and (self.box_lo is None or self.box_hi is None):
            raise ValueError("w_box > 0 needs box_lo and box_hi (see WorkspaceBox)")
        return self

    @property
    def energy_weight(self) -> float:
        """The weight of E: α in "full" mode, δ1 in "split" mode."""
        return self.alpha if self.mode == "full" else self.delta1

    @property
    def accel_weight(self) -> float:
        """γ of ‖a‖² (a "full"-mode term)."""
        return self.gamma if self.mode == "full" else 0.0


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of values [B, K] over the True entries of mask [B, K] (0 when nothing is scored)."""
    m = mask.to(values.dtype)
    return (values * m).sum() / m.sum().clamp(min=1.0)


def velocities(x_m: torch.Tensor, anchor_m: torch.Tensor, dt: float) -> torch.Tensor:
    """v_k = (x_k − x_{k−1}) / Δt for k = 1..H with x_0 = the anchor: [B, H, 6]."""
    return torch.diff(x_m, dim=1, prepend=anchor_m[:, None]) / dt


def accelerations(
    v: torch.Tensor, mask: torch.Tensor, dt: float, anchor_velocity: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """a_k = (v_k − v_{k−1}) / Δt and its mask: k = 1..H with the anchor's velocity, else k = 2..H."""
    if anchor_velocity is not None:
        return torch.diff(v, dim=1, prepend=anchor_velocity[:, None]) / dt, mask
    return torch.diff(v, dim=1) / dt, mask[:, 1:]


def acceleration_energy(
    pred_m: torch.Tensor,
    anchor_m: torch.Tensor | None,
    mask: torch.Tensor | None,
    dt: float,
    anchor_velocity: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean ‖a‖² (m²/s⁴, both arms) over scored steps; without an anchor, differences of pred alone."""
    B, H, _ = pred_m.shape
    mask = torch.ones(B, H, dtype=torch.bool, device=pred_m.device) if mask is None else mask.bool()
    if anchor_m is None:
        v, vmask = torch.diff(pred_m, dim=1) / dt, mask[:, 1:]
        a, amask = torch.diff(v, dim=1) / dt, vmask[:, 1:]
    else:
        a, amask = accelerations(velocities(pred_m, anchor_m, dt), mask, dt, anchor_velocity)
    return _masked_mean((a**2).sum(dim=-1), amask)


def encoder_loss(
    z_corrupt: torch.Tensor,
    z_clean: torch.Tensor,
    pred: torch.Tensor,
    latency: torch.Tensor,
    *,
    gamma1: float = 0.0,
    gamma2: float = 0.0,
    anchor: torch.Tensor | None = None,
    lost: torch.Tensor | None = None,
    dt: float = DT,
    anchor_velocity: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L_enc = ‖ẑ_enc − z_clean‖² + γ1·‖a‖² + γ2·mean(latency·‖ẑ − z_clean‖²).

    ``z_corrupt``/``z_clean`` [B, ...]: encoder latents of the lossy window and of the same window without
    loss; z_clean is detached here (a target, never trained through). The alignment is the per-sample mean
    squared difference. ``pred`` [B, H, 6] in metres (and ``anchor`` [B, 6], ``lost`` [B, H] when given) for
    the acceleration term; ``latency`` [B] in seconds. Returns (L_enc, its terms).
    """
    if z_corrupt.shape != z_clean.shape:
        shapes = f"{tuple(z_corrupt.shape)} vs {tuple(z_clean.shape)}"
        raise ValueError(f"encoder_loss: z_corrupt and z_clean differ in shape: {shapes}")
    target = z_clean.detach()
    per_sample = ((z_corrupt - target) ** 2).flatten(1).mean(dim=1)
    terms = {"enc_align": per_sample.mean()}
    total = terms["enc_align"]
    if gamma1 > 0:
        terms["enc_accel"] = acceleration_energy(pred, anchor, lost, dt, anchor_velocity)
        total = total + gamma1 * terms["enc_accel"]
    if gamma2 > 0:
        terms["enc_latency"] = (latency.to(per_sample.dtype).reshape(-1) * per_sample).mean()
        total = total + gamma2 * terms["enc_latency"]
    return total, terms


class TipcastObjective(nn.Module):
    """The objective as a layer: ``total, terms = objective(pred, target, lost, anchor, net, ...)``.

    ``terms`` holds each active term's raw (unweighted) value, detached for logging, plus ``total``;
    ``total`` = Σ weight·term (with gradient). See the module docstring for the readings of E, Φ and L_enc.
    """

    def __init__(self, config: ObjectiveConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or ObjectiveConfig()
        cw = torch.as_tensor(cfg.coord_weights or (1.0,) * 6, dtype=torch.float32)
        if cw.shape != (6,):
            raise ValueError(f"ObjectiveConfig.coord_weights needs 6 values, got {tuple(cw.shape)}")
        self.register_buffer("coord_weights", cw)
        if cfg.box_lo is not None and cfg.box_hi is not None:
            self.register_buffer("box_lo", torch.as_tensor(cfg.box_lo, dtype=torch.float32))
            self.register_buffer("box_hi", torch.as_tensor(cfg.box_hi, dtype=torch.float32))
            if self.box_lo.shape != (6,) or self.box_hi.shape != (6,):
                raise ValueError("ObjectiveConfig.box_lo/box_hi need 6 values each")
        else:
            self.box_lo = self.box_hi = None

    def phi(self, net: torch.Tensor) -> torch.Tensor:
        """Φ [B] = η1·loss rate + η2·latency + η3·jitter from net [B, 3]."""
        c = self.config
        eta = torch.tensor([c.eta_loss, c.eta_latency, c.eta_jitter], dtype=net.dtype, device=net.device)
        return net @ eta

    def forward(
        self,
        pred: torch.Tensor,
        target: torch.Tensor,
        lost: torch.Tensor,
        anchor: torch.Tensor,
        net: torch.Tensor | None = None,
        *,
        scale: float | torch.Tensor = 1.0,
        offset: float | torch.Tensor = 0.0,
        omega: torch.Tensor | None = None,
        anchor_velocity: torch.Tensor | None = None,
        z_corrupt: torch.Tensor | None = None,
        z_clean: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        B, H, C = pred.shape
        if C != 6 or target.shape != pred.shape or lost.shape != (B, H) or anchor.shape != (B, 6):
            raise ValueError(
                "TipcastObjective: expected pred/target [B, H, 6], lost [B, H], anchor [B, 6]; got "
                f"{tuple(pred.shape)}, {tuple(target.shape)}, {tuple(lost.shape)}, {tuple(anchor.shape)}"
            )
        mask = lost.bool()
        terms: dict[str, torch.Tensor] = {}
        total = self._position(pred, target, mask, net, terms)
        # Motion in metres and seconds, the anchor as step 0.
        x_m = pred * scale + offset
        anchor_m = anchor * scale + offset
        total = self._motion(total, x_m, anchor_m, mask, omega, anchor_velocity, terms)
        if self.config.mode == "split" and self.config.w_enc > 0:
            enc = self._encoder(x_m, anchor_m, mask, net, anchor_velocity, z_corrupt, z_clean, terms)
            total = total + enc

        out = {k: t.detach() for k, t in terms.items()}
        out["total"] = total.detach()
        return total, out

    def _position(self, pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
                  net: torch.Tensor | None, terms: dict[str, torch.Tensor]) -> torch.Tensor:
        """L_pos, weighted per sample by (1 + β·Φ): see the module docstring for why Φ is a weight."""
        c = self.config
        B = pred.shape[0]
        err2 = ((pred - target) ** 2 * self.coord_weights.to(pred.dtype)).sum(dim=-1)  # [B, H]
        terms["mse"] = _masked_mean(err2, mask)
        weight = torch.ones(B, 1, dtype=pred.dtype, device=pred.device)
        if c.beta > 0:
            if net is None or net.shape != (B, 3):
                raise ValueError("TipcastObjective: beta > 0 needs net [B, 3] (loss rate, latency, jitter)")
            phi = self.phi(net.to(pred.dtype))
            terms["phi"] = phi.mean()
            weight = (1.0 + c.beta * phi)[:, None]
        terms["pos"] = _masked_mean(err2 * weight, mask)
        return terms["pos"]

    def _energy(self, speed2: torch.Tensor, mask: torch.Tensor, omega: torch.Tensor | None) -> torch.Tensor:
        """E = λv‖v‖² + λω‖ω‖² over the scored steps."""
        c = self.config
        energy = c.lambda_v * _masked_mean(speed2, mask)
        if c.lambda_omega > 0:
            if omega is None:
                raise ValueError(
                    "TipcastObjective: lambda_omega > 0 needs an angular-velocity input omega [B, H, 6]; "
                    "the position-only models have none, so set lambda_omega = 0"
                )
            energy = energy + c.lambda_omega * _masked_mean((omega**2).sum(dim=-1), mask)
        return energy

    def _motion(self, total: torch.Tensor, x_m: torch.Tensor, anchor_m: torch.Tensor, mask: torch.Tensor,
                omega: torch.Tensor | None, anchor_velocity: torch.Tensor | None,
                terms: dict[str, torch.Tensor]) -> torch.Tensor:
        """``total`` + the motion regularisers and the constraint penalties (both modes), weight·term each,
        added in this order."""
        c = self.config
        need_v = c.energy_weight > 0 or c.w_vmax > 0 or c.w_energy > 0 or c.w_amax > 0 or c.accel_weight > 0
        v = velocities(x_m, anchor_m, c.dt) if need_v else None
        speed2 = (v**2).sum(dim=-1) if need_v else None  # [B, H], both arms
        a = amask = None
        if c.accel_weight > 0 or c.w_amax > 0:
            a, amask = accelerations(v, mask, c.dt, anchor_velocity)
        # (name, weight, thunk): a weight of 0 skips computing the term
        candidates = (
            ("E", c.energy_weight, lambda: self._energy(speed2, mask, omega)),
            ("accel", c.accel_weight, lambda: _masked_mean((a**2).sum(dim=-1), amask)),
            ("pen_sync", c.w_sync, lambda: _masked_mean(
                step_penalty(torch.diff(x_m, dim=1, prepend=anchor_m[:, None]), c.eps_sync), mask)),
            ("pen_box", c.w_box, lambda: _masked_mean(
                box_penalty(x_m, self.box_lo.to(x_m.dtype), self.box_hi.to(x_m.dtype)), mask)),
            ("pen_vmax", c.w_vmax, lambda: _masked_mean(norm_penalty(v, c.v_max), mask)),
            ("pen_amax", c.w_amax, lambda: _masked_mean(norm_penalty(a, c.a_max), amask)),
            ("pen_energy", c.w_energy, lambda: _energy_penalty(speed2, mask, c.dt, c.e_max)),
        )
        for name, w, term in candidates:
            if w > 0:
                terms[name] = term()
                total = total + w * terms[name]
        return total

    def _encoder(self, x_m: torch.Tensor, anchor_m: torch.Tensor, mask: torch.Tensor,
                 net: torch.Tensor | None, anchor_velocity: torch.Tensor | None,
                 z_corrupt: torch.Tensor | None, z_clean: torch.Tensor | None,
                 terms: dict[str, torch.Tensor]) -> torch.Tensor:
        """w_enc · L_enc, the study's encoder loss (split mode)."""
        c = self.config
        B = x_m.shape[0]
        if z_corrupt is None or z_clean is None:
            raise ValueError("TipcastObjective: split mode with w_enc > 0 needs z_corrupt and z_clean")
        if c.gamma2 > 0 and (net is None or net.shape != (B, 3)):
            raise ValueError("TipcastObjective: gamma2 > 0 needs net [B, 3] for the latency")
        latency = net[:, 1] if net is not None else torch.zeros(B, device=x_m.device)
        enc, enc_terms = encoder_loss(
            z_corrupt, z_clean, x_m, latency, gamma1=c.gamma1, gamma2=c.gamma2,
            anchor=anchor_m, lost=mask, dt=c.dt, anchor_velocity=anchor_velocity,
        )  # fmt: skip
        terms.update(enc_terms)
        terms["enc"] = enc
        return c.w_enc * enc


def _energy_penalty(speed2: torch.Tensor, mask: torch.Tensor, dt: float, e_max: float) -> torch.Tensor:
    """Hinge² of the per-sample energy budget Σ_k ‖v_k‖²·Δt ≤ E_max over the scored steps."""
    budget = (speed2 * mask.to(speed2.dtype)).sum(dim=1) * dt  # [B], m²/s
    scored = mask.any(dim=1)
    return _masked_mean(hinge2(budget, e_max)[:, None], scored[:, None])
