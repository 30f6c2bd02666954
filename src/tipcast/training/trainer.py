"""One trainer for every neural estimator (Informer and the deep baselines).

Loop: AdamW, warm-up then cosine (or step) learning rate, gradient clipping, a fresh loss trace per trial
and condition every epoch (``tipcast.training.data``), evaluation on the validation user every
``eval_every`` steps, early stopping and model choice on that evaluation only, checkpoints (``last.pt``
every evaluation, ``best.pt`` at each improvement) written atomically, resume from ``last.pt``.

Budget and reproducibility (documented choice): the budget is ``max_steps`` optimisation steps, so a run
does not depend on the machine's load; ``max_minutes`` is only a safety cap, and when it bites the result
and the last history entry say ``stopped_by = "time"``. An epoch's windows and their order are a function
of (seed, epoch) only, and ``last.pt`` stores the epoch, the next batch within it, the optimiser and
schedule states and torch's / numpy's RNG states (dropout, ProbSparse's key sampling). A run killed after
a checkpoint (even ``kill -9``: the files are written atomically) and resumed therefore continues at the
next batch with the same random numbers and ends with bit-identical weights to an uninterrupted run on the
same machine and thread count (tests/training/test_trainer.py). Checkpoints written before this stored no
batch index or RNG state: they resume at the start of their epoch with the run seed's RNG.

Loss: the target is the truth minus the damped-velocity prior on horizon step k, divided by that step's
training RMS (``FeatureStats.target_scale``): a 1-frame and a 30-frame forecast then weigh alike, so
the short outages of c1 are not drowned by the long bursts of b3. Only horizon steps that are lost in
the sampled trace (the run of losses right after the anchor — the steps this forecast will serve) count.
Extra objective terms come from ``tipcast.objectives`` when the config names them; the study's encoder
loss (``{"mode": "split", "w_enc": w}``) gets the Informer's encoder output on the lossy window (with
gradient) and on the same window with every packet received (no gradient, the same random numbers:
``forward_with_latents``). A model with a linear stage (the default, ``linear_ticks``) gets it fitted in
closed form first (``tipcast.training.linear_stage``, seconds); a resumed run keeps it from ``last.pt``.

Validation metric (documented choice): per condition, RMSE in mm over the lost steps within the horizon
of the validation windows — the same numbers the estimator produces at those ticks, since a lost tick uses
the forecast of the last received packet — divided by the prior's RMSE on the same steps; the score is the
mean of these ratios over the conditions (1.0 = the damped-velocity prior, lower is better), because
the goal is a relative improvement on *every* condition.

Several tasks (documented choice): the training windows of all tasks are pooled (each trial counts alike,
whatever its task), the statistics, prior and linear stage are fitted on the pooled training trials, and
the validation score is the mean over tasks of each task's score, i.e. the mean over conditions × tasks:
a model chosen on the pooled windows would be chosen for the task with the most validation windows.
The checkpoint records the tasks (``tasks``: those of the training trials, ``Trial.task``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from tipcast.io import private_dir
from tipcast.kinematics.augment import speed_augmented
from tipcast.kinematics.recordings.dataset import UNITS
from tipcast.kinematics.trial import Trial
from tipcast.neural.checkpoint import BEST, LAST, save_checkpoint
from tipcast.neural.features import FeatureStats
from tipcast.neural.forecast import forward, predict_source, to_tensors
from tipcast.neural.linear_stage import LinearStage, WithLinearStage
from tipcast.neural.models import build_model
from tipcast.neural.prior import DampedPrior
from tipcast.neural.projection import make_projection
from tipcast.neural.registry import model_params
from tipcast.neural.windows import WindowSource, build_source
from tipcast.training.config import TrainConfig
from tipcast.training.data import by_task, clean_rows, clean_windows, epoch_seed, prepare, send, task_names
from tipcast.training.linear_stage import fit_linear_stage
from tipcast.training.objective_terms import ExtraTerms, project_delta, projection_params
from tipcast.training.resume import data_fingerprint, resume_checkpoint, rng_state, set_rng_state
from tipcast.training.threads import configure_threads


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


def merge_task_metrics(per_task: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """One task's ``window_metrics`` as they are; several tasks' as one: every (task, condition) keyed
    ``"task/condition"``, the score their mean (conditions × tasks), ``task_score`` each task's own."""
    if len(per_task) == 1:
        return next(iter(per_task.values()))
    out: dict[str, Any] = {k: {f"{task}/{c}": v for task, m in per_task.items() for c, v in m[k].items()}
                           for k in ("model_mm", "prior_mm", "ratio")}
    out["score"] = float(np.mean(list(out["ratio"].values()))) if out["ratio"] else float("nan")
    out["task_score"] = {task: m["score"] for task, m in per_task.items()}
    return out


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


def forward_with_latents(model: nn.Module, t: dict[str, torch.Tensor]
                         ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """δ as ``forward`` gives it, and the Informer's encoder output on the lossy window (``z_corrupt``, with
    gradient) and on the clean one (``t["x_enc_clean"]``: ``z_clean``, no gradient).

    The clean encoding replays the RNG state the lossy one started from (and leaves the global state as
    it was), so dropout masks and ProbSparse's key sample are the same in both: on a window without loss
    the two latents are equal and the term is exactly 0, whatever the training-mode randomness."""
    net, stage = (model.net, model.stage) if isinstance(model, WithLinearStage) else (model, None)
    state = torch.get_rng_state()
    delta, z_corrupt = net.forward_with_latent(t["x_enc"], t["x_dec"], t["err_enc"])
    if stage is not None:
        delta = delta + stage(t["x_enc"])
    with torch.random.fork_rng(devices=[]), torch.no_grad():
        torch.set_rng_state(state)
        z_clean = net.encode(t["x_enc_clean"], t["err_enc_clean"])
    return delta, {"z_corrupt": z_corrupt, "z_clean": z_clean}


def make_objective(cfg: TrainConfig, stats: FeatureStats, proj=None):
    """loss(model, tensors) -> scalar: masked MSE of the model's (optionally projected) correction, plus
    the configured ``tipcast.objectives`` terms in metres (the encoder loss with the latents)."""
    scale = torch.tensor(stats.target_scale, dtype=torch.float64)
    extra = ExtraTerms(cfg.objective) if cfg.objective else None
    latents = cfg.uses_encoder_loss

    def loss(model: nn.Module, t: dict[str, torch.Tensor]) -> torch.Tensor:
        delta, z = forward_with_latents(model, t) if latents else (forward(model, t), {})
        if proj is not None:
            delta = project_delta(proj, delta, t["prior"], t["anchor"], scale)
        total = masked_mse(delta, t["target"], t["lost"])
        if extra is not None:
            pred_m = t["prior"] + scale * delta.double()
            total = total + extra(pred_m, t["truth"], t["lost"], t["anchor"], t["net"], **z).to(total.dtype)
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
    taps = stage.tap_positions
    if stage.gate:  # two maps: the windows with holes in their last `gate` ticks, and the clean ones
        g = stage.gate
        weight, bias, report = fit_linear_stage(sources, val_src, prior, stats, taps, gate=(g, False))
        wc, bc, report["clean"] = fit_linear_stage(sources, val_src, prior, stats, taps, gate=(g, True))
        stage.load_solution(weight, bias, clean=(wc, bc))
    else:
        weight, bias, report = fit_linear_stage(sources, val_src, prior, stats, taps)
        stage.load_solution(weight, bias)
    report["fit_s"] = time.perf_counter() - t0
    if progress:
        used = sum(lam is not None for lam in report["lambda"])
        tqdm.write(f"linear stage: {stage.n_taps} ticks{', gated' if stage.gate else ''}, corrects {used}/"
                   f"{len(report['lambda'])} horizon steps, validation MSE ratio at k=1: "
                   f"{report['val_mse_ratio'][0]:.3f} ({report['fit_s']:.0f} s)")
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
    #: why the run ended: "steps" (max_steps reached), "patience" (early stop) or "time" (the safety cap)
    stopped_by: str = "steps"


@dataclass
class _Progress:
    """The loop's position and bookkeeping: what ``last.pt`` must hold to continue exactly where it was."""

    step: int = 0
    epoch: int = 0
    batch: int = 0  # next batch of ``epoch`` to train on
    elapsed: float = 0.0
    best: float = float("inf")
    best_step: int = 0
    bad: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)
    stopped_by: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"step": self.step, "epoch": self.epoch, "batch": self.batch, "elapsed_s": self.elapsed,
                "best_score": self.best, "best_step": self.best_step, "bad_evals": self.bad,
                "history": self.history, "stopped_by": self.stopped_by}

    @classmethod
    def from_checkpoint(cls, ck: dict[str, Any]) -> _Progress:
        # "batch" is absent from checkpoints written before mid-epoch resume: they restarted the epoch
        return cls(step=ck["step"], epoch=ck["epoch"], batch=ck.get("batch", 0), elapsed=ck["elapsed_s"],
                   best=ck["best_score"], best_step=ck["best_step"], bad=ck["bad_evals"],
                   history=list(ck["history"]))  # stopped_by stays None: a resume may extend the budget


@dataclass
class _Setup:
    """What a run is trained with besides its weights: fitted once, or read back from ``last.pt``."""

    prior: DampedPrior
    stats: FeatureStats
    proj_params: dict[str, list[float]] | None
    linear_report: dict[str, Any] | None = None

    @classmethod
    def fit(cls, cfg: TrainConfig, train_trials: Sequence[Trial], prior: DampedPrior | None) -> _Setup:
        fitted_prior, stats = prepare(train_trials, cfg.train_conditions, cfg.features, cfg.seed)
        proj_params = projection_params(train_trials) if cfg.projection else None
        return cls(prior or fitted_prior, stats, proj_params)

    @classmethod
    def from_checkpoint(cls, ck: dict[str, Any]) -> _Setup:
        return cls(DampedPrior.from_dict(ck["prior"]), FeatureStats.from_dict(ck["stats"]),
                   ck.get("projection"), ck.get("linear_stage"))


def _restore(ck: dict[str, Any], path: Path, model: nn.Module, opt: torch.optim.Optimizer,
             sched: torch.optim.lr_scheduler.LRScheduler) -> _Progress:
    """Weights, optimiser, schedule and RNG states from ``last.pt``: the run continues as if never stopped."""
    try:
        model.load_state_dict(ck["model_state"])
    except RuntimeError as e:
        first = str(e).splitlines()[1:2]
        raise ValueError(f"{path} holds a {ck.get('model_name')} trained with another model or feature "
                         f"setting than this config (first mismatch: {first}); train into a fresh --out "
                         f"directory or delete {LAST} to start over") from e
    opt.load_state_dict(ck["optim_state"])
    sched.load_state_dict(ck["sched_state"])
    if "rng" in ck:  # absent from checkpoints written before exact resume: their RNG restarts from the seed
        set_rng_state(ck["rng"])
    return _Progress.from_checkpoint(ck)


def _epoch_order(cfg: TrainConfig, train_trials: Sequence[Trial], setup: _Setup, epoch: int
                 ) -> tuple[WindowSource, np.ndarray | None, np.ndarray, int]:
    """One epoch's windows (fresh traces of every training trial under every training condition), the
    clean rows of the same streams when the encoder loss needs them (else None), the windows' order and
    the number of batches: a function of (seed, epoch) only, so a resumed run rebuilds them."""
    streams = send(train_trials, cfg.train_conditions, [epoch_seed(cfg.seed, epoch)])
    src = build_source(streams, setup.prior, setup.stats, cfg.features, groups=cfg.train_conditions)
    if len(src) == 0:
        raise ValueError("no training window: the training streams have no loss after a received packet")
    clean = clean_rows(streams, setup.prior, setup.stats, cfg.features) if cfg.uses_encoder_loss else None
    order = np.random.default_rng([cfg.seed, epoch]).permutation(len(src))
    return src, clean, order, max(1, len(order) // cfg.batch_size)


def _sgd_step(model: nn.Module, opt: torch.optim.Optimizer, sched: torch.optim.lr_scheduler.LRScheduler,
              objective, t: dict[str, torch.Tensor], grad_clip: float) -> torch.Tensor:
    loss = objective(model, t)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if grad_clip > 0:
        nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    opt.step()
    sched.step()
    return loss


def _stop_reason(cfg: TrainConfig, run: _Progress) -> str | None:
    """Checked after every step: the step budget first (the protocol's), then the wall-clock safety cap."""
    if run.step >= cfg.max_steps:
        return "steps"
    if run.elapsed >= cfg.max_minutes * 60.0:
        return "time"
    return None


class _Run:
    """One training run: the model, its optimiser and schedule, the validation windows and the progress."""

    def __init__(self, cfg: TrainConfig, train_trials: Sequence[Trial], val_trials: Sequence[Trial],
                 out_dir: Path, ck: dict[str, Any] | None, prior: DampedPrior | None, progress: bool,
                 data: dict[str, Any] | None = None) -> None:
        self.cfg, self.train_trials, self.out_dir, self.data = cfg, train_trials, out_dir, data
        self.recording: dict[str, Any] | None = None
        self.params = model_params(cfg.model, cfg.model_params)
        self.setup = _Setup.from_checkpoint(ck) if ck is not None else _Setup.fit(cfg, train_trials, prior)
        self.proj = make_projection(self.setup.proj_params)
        self.model = build_model(cfg.model, cfg.features, self.params)
        self.tasks = task_names(train_trials)
        if ck is not None and ck.get("tasks", self.tasks) != self.tasks:  # runs before tasks had none
            raise ValueError(f"{out_dir / LAST} was trained on tasks {ck['tasks']}, not {self.tasks}; train "
                             f"into a fresh --out directory or delete {LAST} to start over")
        self.val_src, self.val_srcs = self._val_sources(val_trials)
        self.objective = make_objective(cfg, self.setup.stats, self.proj)
        if ck is None and isinstance(self.model, WithLinearStage):
            self.setup.linear_report = _fit_stage(self.model.stage, cfg, train_trials, self.val_src,
                                                  self.setup.prior, self.setup.stats, progress)
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, lr_lambda(cfg))
        self.run = _restore(ck, out_dir / LAST, self.model, self.opt, self.sched) if ck else _Progress()
        self.bar = tqdm(total=cfg.max_steps, initial=self.run.step, disable=not progress,
                        desc=f"train {cfg.model}", dynamic_ncols=True)

    def _val_sources(self, val_trials: Sequence[Trial]) -> tuple[WindowSource, dict[str, WindowSource]]:
        """The validation windows of all tasks pooled (the linear stage chooses its λ on them) and per task
        (the score); one task: the same source."""
        cfg, s = self.cfg, self.setup

        def source(trials: Sequence[Trial]) -> WindowSource:
            return build_source(send(trials, cfg.val_conditions, range(cfg.val_traces)), s.prior, s.stats,
                                cfg.features, groups=cfg.val_conditions)

        tasks = by_task(val_trials)
        pooled = source(val_trials)
        if len(tasks) <= 1:
            return pooled, {task: pooled for task in tasks}
        return pooled, {task: source(trials) for task, trials in tasks.items()}

    def save(self, name: str) -> None:
        s = self.setup
        save_checkpoint(self.out_dir / name, {
            "model_name": self.cfg.model, "model_params": self.params, "model_state": self.model.state_dict(),
            "optim_state": self.opt.state_dict(), "sched_state": self.sched.state_dict(),
            **self.run.to_dict(),
            "rng": rng_state(), "config": self.cfg.to_dict(), "data": self.data, "tasks": self.tasks,
            "recording": self.recording,
            "stats": s.stats.to_dict(),
            "prior": s.prior.to_dict(), "projection": s.proj_params, "linear_stage": s.linear_report})

    def evaluate(self, loss: torch.Tensor) -> None:
        """Validation score, early-stopping count, ``best.pt`` on improvement, ``last.pt`` always."""
        run, cfg = self.run, self.cfg
        m = merge_task_metrics({task: window_metrics(self.model, src, self.setup.prior, self.setup.stats,
                                                     self.proj) for task, src in self.val_srcs.items()})
        run.history.append({"step": run.step, "elapsed_s": run.elapsed, "loss": loss.item(),
                            "lr": self.sched.get_last_lr()[0], "score": m["score"], "val_mm": m["model_mm"],
                            "prior_mm": m["prior_mm"], **({"task_score": m["task_score"]}
                                                          if "task_score" in m else {})})
        self.bar.set_postfix(loss=f"{loss.item():.3f}", val=f"{m['score']:.4f}")
        improved = m["score"] < run.best
        if improved:
            run.best, run.best_step, run.bad = m["score"], run.step, 0
        else:
            run.bad += 1
        if run.stopped_by is None and run.bad >= cfg.patience:
            run.stopped_by = "patience"
        if run.stopped_by is not None:
            run.history[-1]["stopped_by"] = run.stopped_by
        if improved:
            self.save(BEST)
        self.save(LAST)

    def epoch(self, t0: float, on_checkpoint: Callable[[int, float], None] | None) -> None:
        """The rest of the current epoch (from ``run.batch``), or up to the stop."""
        run, cfg, s = self.run, self.cfg, self.setup
        epoch = run.epoch
        src, clean, order, n_batches = _epoch_order(cfg, self.train_trials, s, epoch)
        while run.epoch == epoch and run.stopped_by is None:
            idx = order[run.batch * cfg.batch_size: (run.batch + 1) * cfg.batch_size]
            t = to_tensors(src.batch(idx, s.prior, s.stats))
            if clean is not None:
                t.update({k: torch.from_numpy(v) for k, v in clean_windows(clean, src, idx).items()})
            loss = _sgd_step(self.model, self.opt, self.sched, self.objective, t, cfg.grad_clip)
            run.step, run.batch = run.step + 1, run.batch + 1
            if run.batch == n_batches:
                run.epoch, run.batch = epoch + 1, 0
            self.bar.update(1)
            run.elapsed = time.perf_counter() - t0
            run.stopped_by = _stop_reason(cfg, run)
            if run.step % cfg.eval_every == 0 or run.stopped_by is not None:
                self.evaluate(loss)
                if on_checkpoint is not None:
                    on_checkpoint(run.step, run.history[-1]["score"])


def train(cfg: TrainConfig, train_trials: Sequence[Trial], val_trials: Sequence[Trial], out_dir: Path | str,
          resume: bool = True, progress: bool = True, prior: DampedPrior | None = None,
          on_checkpoint: Callable[[int, float], None] | None = None,
          recording: dict[str, Any] | None = None) -> TrainResult:
    """Train ``cfg.model`` on ``train_trials`` (and their replays at ``cfg.speed_augment``), choose on
    ``val_trials``; checkpoints in ``out_dir``.

    ``on_checkpoint(step, score)`` runs after each evaluation's ``last.pt`` is written, with that
    evaluation's validation score: tests stop a run there to resume it, ``tipcast tune`` prunes a trial
    there (an exception it raises leaves a resumable run behind). ``recording``: the checkpoint's rate,
    units and datasets (default: the trials' rate, SI), checked at use (``neural.checkpoint.check_rate``).
    """
    out_dir = private_dir(out_dir)
    data = data_fingerprint(train_trials, val_trials)  # resumed only by a run of the same config and data
    ck = resume_checkpoint(out_dir, cfg, data) if resume else None
    train_trials = speed_augmented(train_trials, cfg.speed_augment)  # the trials themselves when empty
    configure_threads(cfg.num_threads)
    seed_everything(cfg.seed)
    r = _Run(cfg, train_trials, val_trials, out_dir, ck, prior, progress, data)
    r.recording = recording or {"rate_hz": float(train_trials[0].rate_hz), "units": dict(UNITS),
                                "datasets": []}
    run = r.run
    t0, start_step, session_t0 = time.perf_counter() - run.elapsed, run.step, time.perf_counter()
    r.model.train()
    if run.step >= cfg.max_steps:
        run.stopped_by = "steps"
    elif run.bad >= cfg.patience:
        run.stopped_by = "patience"
    while run.stopped_by is None:
        r.epoch(t0, on_checkpoint)
    r.bar.close()
    run.elapsed = time.perf_counter() - t0
    return TrainResult(out_dir=out_dir, best_score=run.best, best_step=run.best_step, steps=run.step,
                       elapsed_s=run.elapsed,
                       steps_per_s=(run.step - start_step) / max(time.perf_counter() - session_t0, 1e-9),
                       history=run.history, stopped_by=run.stopped_by)
