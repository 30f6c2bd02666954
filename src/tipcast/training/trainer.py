"""One trainer for every neural estimator (Informer and the deep baselines).

Loop: AdamW, warm-up then cosine (or step) learning rate, gradient clipping, a fresh loss trace per trial
and condition every epoch (``tipcast.training.data``), evaluation on the validation user every
``eval_every`` steps, early stopping and model choice on that evaluation only, checkpoints (``last.pt``
every evaluation, ``best.pt`` at each improvement) written atomically, resume from ``last.pt``.

Loss: the target is the truth minus the damped-velocity prior on horizon step k, divided by that step's
training RMS (``FeatureStats.target_scale``): a 1-frame and a 30-frame forecast then weigh alike, so
the short outages of c1 are not drowned by the long bursts of b3. Only horizon steps that are lost in
the sampled trace (the run of losses right after the anchor — the steps this forecast will serve) count.
Extra objective terms come from ``tipcast.objectives`` when the config names them. A model with a linear
stage (the default, ``linear_ticks``) gets it fitted in closed form before the first step
(``tipcast.training.linear_stage``, a few seconds); a resumed run keeps the fitted stage from ``last.pt``.

Validation metric (documented choice): per condition, RMSE in mm over the lost steps within the horizon
of the validation windows — the same numbers the estimator produces at those ticks, since a lost tick uses
the forecast of the last received packet — divided by the prior's RMSE on the same steps; the score is the
mean of these ratios over the conditions (1.0 = the damped-velocity prior, lower is better), because
the goal is a relative improvement on *every* condition.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from tipcast.kinematics.trial import Trial
from tipcast.neural.checkpoint import BEST, LAST, load_checkpoint, save_checkpoint
from tipcast.neural.features import FeatureStats
from tipcast.neural.forecast import forward, predict_source, to_tensors
from tipcast.neural.linear_stage import LinearStage, WithLinearStage
from tipcast.neural.models import build_model
from tipcast.neural.prior import DampedPrior
from tipcast.neural.projection import make_projection
from tipcast.neural.registry import model_params
from tipcast.neural.windows import WindowSource, build_source
from tipcast.training.config import TrainConfig
from tipcast.training.data import epoch_seed, prepare, send
from tipcast.training.linear_stage import fit_linear_stage
from tipcast.training.objective_terms import ExtraTerms, project_delta, projection_params


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)


def masked_mse(pred: torch.Tensor, target: torch.Tensor, lost: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the lost horizon steps (all 6 coordinates), normalised units."""
    w = lost.to(pred.dtype)[..., None]
    return ((pred - target) ** 2 * w).sum() / (w.sum() * pred.shape[-1]).clamp_min(1.0)


def window_metrics(model: nn.Module, source: WindowSource, prior: DampedPrior, stats: FeatureStats,
                   proj=None) -> dict[str, Any]:
    """Per-condition RMSE (mm) on lost horizon steps for the model and the prior, and the score."""
    fc, b = predict_source(model, source, prior, stats, proj=proj)
    return forecast_metrics(fc, b, source.groups)


def forecast_metrics(fc: np.ndarray, b: dict[str, np.ndarray], groups: Sequence[str]) -> dict[str, Any]:
    """``window_metrics`` for given forecasts (N, H, 6) in metres and the windows' ``prior``, ``truth``,
    ``lost``, ``group`` fields (``WindowSource.batch``): per condition model / prior RMSE and their ratio."""
    out: dict[str, Any] = {"model_mm": {}, "prior_mm": {}, "ratio": {}}
    for gi, name in enumerate(groups):
        sel = b["group"] == gi
        lost = b["lost"][sel]
        if not lost.any():
            continue
        e_m = (fc[sel] - b["truth"][sel])[lost]
        e_p = (b["prior"][sel] - b["truth"][sel])[lost]
        m, p = 1e3 * math.sqrt(float((e_m**2).mean())), 1e3 * math.sqrt(float((e_p**2).mean()))
        out["model_mm"][name], out["prior_mm"][name], out["ratio"][name] = m, p, m / p
    out["score"] = float(np.mean(list(out["ratio"].values()))) if out["ratio"] else float("nan")
    return out


def lr_lambda(cfg: TrainConfig):
    def f(step: int) -> float:
        if step < cfg.warmup_steps:
            return (step + 1) / cfg.warmup_steps
        if cfg.schedule == "constant":
            return 1.0
        if cfg.schedule == "step":
            return cfg.step_gamma ** sum(step >= m * cfg.max_steps for m in (0.5, 0.75))
        frac = min(1.0, (step - cfg.warmup_steps) / max(1, cfg.max_steps - cfg.warmup_steps))
        return 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * frac))

    return f


def make_objective(cfg: TrainConfig, stats: FeatureStats, proj=None):
    """loss(δ, tensors) -> scalar: masked MSE of the (optionally projected) correction, plus the configured
    ``tipcast.objectives`` terms in metres."""
    scale = torch.tensor(stats.target_scale, dtype=torch.float64)
    extra = ExtraTerms(cfg.objective) if cfg.objective else None

    def loss(delta: torch.Tensor, t: dict[str, torch.Tensor]) -> torch.Tensor:
        if proj is not None:
            delta = project_delta(proj, delta, t["prior"], t["anchor"], scale)
        total = masked_mse(delta, t["target"], t["lost"])
        if extra is not None:
            pred_m = t["prior"] + scale * delta.double()
            total = total + extra(pred_m, t["truth"], t["lost"], t["anchor"], t["net"]).to(total.dtype)
        return total

    return loss


def _fit_stage(stage: LinearStage, cfg: TrainConfig, train_trials: Sequence[Trial], val_src: WindowSource,
               prior: DampedPrior, stats: FeatureStats, progress: bool) -> dict[str, Any]:
    """Closed-form fit of the linear stage on ``cfg.linear_traces`` sets of training traces (seeds apart
    from the epochs' and the evaluation's), λ per horizon step chosen on the validation windows."""
    t0 = time.perf_counter()
    conds = cfg.train_conditions
    sources = [build_source(send(train_trials, conds, [epoch_seed(cfg.seed, -2 - i)]), prior, stats,
                            cfg.features, groups=conds) for i in range(cfg.linear_traces)]
    weight, bias, report = fit_linear_stage(sources, val_src, prior, stats, stage.n_ticks)
    stage.load_solution(weight, bias)
    report["fit_s"] = time.perf_counter() - t0
    if progress:
        used = sum(lam is not None for lam in report["lambda"])
        tqdm.write(f"linear stage: {stage.n_ticks} ticks, corrects {used}/{len(report['lambda'])} horizon "
                   f"steps, validation MSE ratio at k=1: {report['val_mse_ratio'][0]:.3f} "
                   f"({report['fit_s']:.0f} s)")
    return report


@dataclass
class TrainResult:
    out_dir: Path
    best_score: float
    best_step: int
    steps: int
    elapsed_s: float
    steps_per_s: float
    history: list[dict[str, Any]] = field(default_factory=list)


def train(cfg: TrainConfig, train_trials: Sequence[Trial], val_trials: Sequence[Trial], out_dir: Path | str,
          resume: bool = True, progress: bool = True, prior: DampedPrior | None = None) -> TrainResult:
    """Train ``cfg.model`` on ``train_trials``, choose on ``val_trials``; checkpoints in ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.num_threads)
    seed_everything(cfg.seed)
    fcfg = cfg.features
    params = model_params(cfg.model, cfg.model_params)

    state: dict[str, Any] | None = None
    if resume and (out_dir / LAST).is_file():
        state = load_checkpoint(out_dir / LAST)
        prior = DampedPrior.from_dict(state["prior"])
        stats = FeatureStats.from_dict(state["stats"])
        proj_params = state.get("projection")
    else:
        fitted_prior, stats = prepare(train_trials, cfg.train_conditions, fcfg, cfg.seed)
        prior = prior or fitted_prior
        proj_params = projection_params(train_trials) if cfg.projection else None
    proj = make_projection(proj_params)

    model = build_model(cfg.model, fcfg, params)
    val_streams = send(val_trials, cfg.val_conditions, range(cfg.val_traces))
    val_src = build_source(val_streams, prior, stats, fcfg, groups=cfg.val_conditions)
    objective = make_objective(cfg, stats, proj)
    linear_report = state.get("linear_stage") if state is not None else None
    if state is None and isinstance(model, WithLinearStage):
        linear_report = _fit_stage(model.stage, cfg, train_trials, val_src, prior, stats, progress)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(cfg))
    step, epoch, elapsed, best, best_step, bad = 0, 0, 0.0, float("inf"), 0, 0
    history: list[dict[str, Any]] = []
    if state is not None:
        try:
            model.load_state_dict(state["model_state"])
        except RuntimeError as e:
            first = str(e).splitlines()[1:2]
            raise ValueError(f"{out_dir / LAST} holds a {state.get('model_name')} trained with another model "
                             f"or feature setting than this config (first mismatch: {first}); "
                             f"train into a fresh --out directory or delete {LAST} to start over") from e
        opt.load_state_dict(state["optim_state"])
        sched.load_state_dict(state["sched_state"])
        step, epoch, elapsed = state["step"], state["epoch"], state["elapsed_s"]
        best, best_step, bad, history = state["best_score"], state["best_step"], state["bad_evals"], \
            list(state["history"])

    def payload() -> dict[str, Any]:
        return {"model_name": cfg.model, "model_params": params, "model_state": model.state_dict(),
                "optim_state": opt.state_dict(), "sched_state": sched.state_dict(), "step": step,
                "epoch": epoch, "elapsed_s": elapsed, "best_score": best, "best_step": best_step,
                "bad_evals": bad, "history": history, "config": cfg.to_dict(), "stats": stats.to_dict(),
                "prior": prior.to_dict(), "projection": proj_params, "linear_stage": linear_report}

    budget_s = cfg.max_minutes * 60.0
    t0, start_step, session_t0 = time.perf_counter() - elapsed, step, time.perf_counter()
    bar = tqdm(total=cfg.max_steps, initial=step, disable=not progress, desc=f"train {cfg.model}",
               dynamic_ncols=True)
    model.train()
    stop = step >= cfg.max_steps or bad >= cfg.patience
    while not stop:
        # one epoch: fresh traces of every training trial under every training condition
        src = build_source(send(train_trials, cfg.train_conditions, [epoch_seed(cfg.seed, epoch)]),
                           prior, stats, fcfg, groups=cfg.train_conditions)
        if len(src) == 0:
            raise ValueError("no training window: the training streams have no loss after a received packet")
        order = np.random.default_rng([cfg.seed, epoch]).permutation(len(src))
        for i in range(max(1, len(order) // cfg.batch_size)):
            b = src.batch(order[i * cfg.batch_size: (i + 1) * cfg.batch_size], prior, stats)
            t = to_tensors(b)
            loss = objective(forward(model, t), t)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            sched.step()
            step += 1
            bar.update(1)
            elapsed = time.perf_counter() - t0
            last_step = step >= cfg.max_steps or elapsed >= budget_s
            if step % cfg.eval_every == 0 or last_step:
                m = window_metrics(model, val_src, prior, stats, proj)
                history.append({"step": step, "elapsed_s": elapsed, "loss": loss.item(),
                                "lr": sched.get_last_lr()[0], "score": m["score"], "val_mm": m["model_mm"],
                                "prior_mm": m["prior_mm"]})
                bar.set_postfix(loss=f"{loss.item():.3f}", val=f"{m['score']:.4f}")
                if m["score"] < best:
                    best, best_step, bad = m["score"], step, 0
                    save_checkpoint(out_dir / BEST, payload())
                else:
                    bad += 1
                save_checkpoint(out_dir / LAST, payload())
                if bad >= cfg.patience:
                    last_step = True
            if last_step:
                stop = True
                break
        epoch += 1
    bar.close()
    elapsed = time.perf_counter() - t0
    done = step - start_step
    return TrainResult(out_dir=out_dir, best_score=best, best_step=best_step, steps=step, elapsed_s=elapsed,
                       steps_per_s=done / max(time.perf_counter() - session_t0, 1e-9),
                       history=history)
