"""Benchmark profiles: how much of the protocol one ``tipcast benchmark`` run does, as one small dataclass.

- ``quick`` is ``make run``: the whole pipeline (every estimator, every condition, the report) in <= 10
  minutes on 2 shared cores, so the neural models get tiny training budgets and the numbers show the
  *pipeline* works, not what the models can reach.
- ``full`` is the protocol as written (PROTOCOL.md): K = 5 traces, 3 training seeds, 800 training steps per
  model (the budget of every neural comparison in BENCHMARKS.md), every ablation.
- ``louo`` is ``full`` on the 8 leave-one-user-out folds (``--louo`` implied) for the classical estimators
  and the Informer (one seed, no ablations): 8 trainings instead of 8 × 30.

Tests build their own tiny profile with ``Profile(...)`` / ``dataclasses.replace``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from tipcast.estimators.registry import ESTIMATORS
from tipcast.network import CONDITIONS
from tipcast.neural.registry import MODEL_NAMES

#: the estimator whose ablations the report tabulates and which Table II / Fig. 4 put beside the best baseline
PROPOSED = "informer"
#: the live path's default: the online combination of the proposed model and damped velocity
#: (``tipcast.estimators.combined``); scored around the proposed model of every seed, no training of its own
COMBINED = "combined"
#: the estimators whose cells score the bound and the governor in the small profiles: the live path's
#: default (damped velocity), the proposed model and the combination of the two. The governor is a
#: tick-by-tick loop (~30 µs a tick on one core), so all twelve would add about half to ``make run``;
#: ``full`` scores every estimator (``safety=None``), and ``tipcast evaluate --intervals 0.95 --governor``
#: any one.
LIVE_SAFETY = ("damped-velocity", PROPOSED, COMBINED)


@dataclass(frozen=True)
class Ablation:
    """One variant of the proposed model: ``TrainConfig`` overrides relative to the base Informer.

    ``overrides`` are merged into the base training config one level deep (``model_params`` and
    ``features`` are dicts of their own), so ``{"model_params": {"pos_aware_lambda": 1.0}}`` changes λ1 only.
    """

    name: str  # file-name safe id, e.g. "no-netfeat"
    label: str  # what the report prints, e.g. "network features off"
    overrides: dict[str, Any] = field(default_factory=dict)


#: every ablation of the Informer issue, each one switch away from the base Informer (trainer defaults:
#: λ1 = 0, network features on, position MSE only, no projection, the linear stage on). Objective terms are
#: ``tipcast.objectives.ObjectiveConfig`` weights, set by order of magnitude so that each term is a visible
#: fraction of the O(1) normalised position loss (not tuned: tuning would need validation-only sweeps).
#: "prior alone" needs no training (``grid.PRIOR``). The encoder loss L_enc (split mode, off by default) is
#: not in the grid: its ablation on user C is ``experiments/neural_ablations``.
ALL_ABLATIONS: tuple[Ablation, ...] = (
    Ablation("pos-aware", "M_pos on (λ1 = 1)", {"model_params": {"pos_aware_lambda": 1.0}}),
    Ablation("no-netfeat", "network features off", {"features": {"network_features": False}}),
    Ablation("full-attn", "full attention instead of ProbSparse", {"model_params": {"attention": "full"}}),
    Ablation("obj-energy", "+ energy term α·E (α = 10)", {"objective": {"alpha": 10.0}}),
    Ablation("obj-accel", "+ acceleration term γ·‖a‖² (γ = 0.01)", {"objective": {"gamma": 0.01}}),
    Ablation("obj-network", "+ network weighting (1 + β·Φ) (β = 1)", {"objective": {"beta": 1.0}}),
    Ablation("obj-constraints", "+ constraint penalties (sync step, v_max, a_max; w = 1)",
             {"objective": {"w_sync": 1.0, "w_vmax": 1.0, "w_amax": 1.0}}),
    Ablation("projection", "+ projection layer (box + step)", {"projection": True}),
    Ablation("no-linear-stage", "linear stage off (network on the bare prior)",
             {"model_params": {"linear_ticks": 0}}),
    # lr 0: the network's zero-initialised output layer stays zero, so the estimator is prior + stage
    Ablation("stage-alone", "linear stage alone (network untrained)",
             {"lr": 0.0, "max_steps": 1, "warmup_steps": 1}),
)


@dataclass(frozen=True)
class Profile:
    """What one benchmark run trains and scores."""

    name: str
    classical: tuple[str, ...] = tuple(ESTIMATORS)
    neural: tuple[str, ...] = MODEL_NAMES
    conditions: tuple[str, ...] = tuple(CONDITIONS)
    traces: int = 5  # K loss traces per test trial and condition (seeds 0..K-1)
    seeds: int = 3  # training seeds of every neural model
    #: ``TrainConfig`` overrides for every neural model (the training budget); {} = the trainer's defaults
    train: dict[str, Any] = field(default_factory=dict)
    ablations: tuple[Ablation, ...] = ALL_ABLATIONS
    ablation_seeds: int | None = None  # None: as many as ``seeds``
    playout_delays: tuple[int, ...] = (0, 1, 2, 4, 8)  # D, frames
    figure_condition: str = "b2"  # bursty condition of the Fig. 4 analogue
    combined: bool = True  # also score ``COMBINED`` around the proposed model of every seed (if it is run)
    #: the estimators whose un-ablated cells also score the bound and the governor (None: every one)
    safety: tuple[str, ...] | None = LIVE_SAFETY

    def __post_init__(self) -> None:
        if self.traces < 1 or self.seeds < 1:
            raise ValueError(f"profile {self.name}: traces and seeds must be >= 1")
        unknown = [c for c in self.classical if c not in ESTIMATORS]
        unknown += [m for m in self.neural if m not in MODEL_NAMES]
        if unknown:
            raise ValueError(f"profile {self.name}: unknown estimator(s) {unknown}")
        if self.ablations and PROPOSED not in self.neural:
            raise ValueError(f"profile {self.name}: ablations need {PROPOSED!r} among the neural models")
        if 0 not in self.playout_delays or any(d < 0 for d in self.playout_delays):
            raise ValueError(
                f"profile {self.name}: playout_delays must be >= 0 and include 0 (the causal case)"
            )

    def scores_safety(self, estimator: str) -> bool:
        return self.safety is None or estimator in self.safety

    @property
    def scores_combined(self) -> bool:
        return self.combined and PROPOSED in self.neural

    @property
    def n_ablation_seeds(self) -> int:
        return self.seeds if self.ablation_seeds is None else min(self.ablation_seeds, self.seeds)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


#: ``make run``: 200 training steps per neural model (1 seed; ~25 s each on a core), 1 trace, validation on 4
#: conditions, two ablations. Budgets are steps, so the same command gives the same models on a loaded
#: machine; the minutes are only a safety cap (recorded as ``stopped_by: "time"`` when it bites).
QUICK = Profile(
    name="quick",
    traces=1,
    seeds=1,
    train={"max_minutes": 10.0, "max_steps": 200, "eval_every": 50, "warmup_steps": 20, "patience": 4,
           "val_traces": 1, "val_conditions": ["c1", "c3", "c6", "b2"], "num_threads": 1, "linear_traces": 1},
    ablations=tuple(a for a in ALL_ABLATIONS if a.name in ("pos-aware", "no-netfeat")),
)

#: between the two, for measuring the engine (``python -m experiments engine scaling``): every estimator,
#: every condition, 2 traces, 300 training steps per neural model, no ablations.
MEDIUM = Profile(name="medium", traces=2, seeds=1, train={**QUICK.train, "max_steps": 300}, ablations=())

#: the protocol as written: K = 5, 3 seeds, every ablation. The ablation variants are trained with 1 seed
#: (seed 0, compared with the base Informer's seed 0). 800 steps per training, not the trainer's 3000: every
#: neural number in BENCHMARKS.md (model choice, ablations, the linear stage, the combination) was measured at
#: 800 steps, and 29 trainings of 3000 steps alone would take ~3 h on 2 cores (the 2 h target of issue 13).
#: One thread per training, so ``--workers N`` trains N models at once on N cores; the wall-clock cap is a
#: safety net, far above what the step budget takes. Every estimator's cells score the bound and the governor.
FULL = Profile(name="full", traces=5, seeds=3, ablation_seeds=1,
               train={"num_threads": 1, "max_minutes": 120.0, "max_steps": 800}, safety=None)

#: leave-one-user-out (8 folds, each test user once; ``--louo`` implied): the classical estimators, the
#: Informer (seed 0, the full profile's budget) and its combination with damped velocity (the live path's
#: default: per test user the bare model is worse than damped velocity on some bursts, and the combination
#: is what is meant to stop that); no other network, no ablation.
LOUO = Profile(name="louo", traces=5, seeds=1, neural=(PROPOSED,), ablations=(), train=FULL.train)

PROFILES: dict[str, Profile] = {p.name: p for p in (QUICK, MEDIUM, FULL, LOUO)}

#: seconds of a reference ``make run`` (the quick profile on the synthetic data, 2 workers on the 2-core dev
#: machine, load average 8-13 from other sessions): (classical part, the rest). The classical part is
#: measured (181 s, 22 Dec 2026; 106 s at load 4-5); the rest is an estimate from that day's first
#: training (the transformer, 474 s for 200 steps) times the trainings' ``schedule.TRAIN_COST`` sum (12.2)
#: over 2 workers, plus ~5 s a neural cell: ~1300 s. Replace both with a full run's numbers (``runs.json``)
#: on a quiet machine. Only for the "about N min" a run prints after its first table, scaled by its own
#: classical part; no result depends on it, and it is not part of the profile, so changing it changes no
#: benchmark folder's config.
REFERENCE_S: dict[str, tuple[float, float]] = {"quick": (181.0, 1300.0)}


def get_profile(name: str) -> Profile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown profile {name!r}; expected one of {', '.join(PROFILES)}") from None
