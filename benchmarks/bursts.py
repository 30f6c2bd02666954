"""Long bursts (issue 12 item 3): the beyond-horizon rule, and model variants, as ratios to the best classical
estimator per condition — paired (same traces for every estimator), K traces, one row per seed.

Two commands:

    # the beyond-horizon rule on given checkpoints (no training): hold, prior, decay with each τ
    python benchmarks/bursts.py beyond --data ../shared/data/jigsaws --runs R/kt_s0,R/kt_s1,R/kt_s2 \
        --taus 4,8,16,32,64 --eval-set val --out runs/bursts
    # model variants against a baseline (each a list of run directories, one per seed, same seeds)
    python benchmarks/bursts.py arms --data ../shared/data/jigsaws --arm base=R/kt_s0,R/kt_s1,R/kt_s2 \
        --arm gated=runs/gated_s0,runs/gated_s1,runs/gated_s2 --eval-set test --out runs/bursts

For each task of ``--tasks`` (each scored separately; a checkpoint trained on Knot_Tying runs on
Needle_Passing as it is): the classical estimators and every neural one are fitted on the task's training
users (``fit_streams``: the classical parameters, the neural mean position and plausibility gate), then
every estimator estimates the same streams of ``--eval-set`` (``val``: user C, where choices are made;
``test``: users E, I) — each trial through each condition with trace seeds 0..K-1. Per condition: RMSE in
mm on the lost steps (pooled, as ``rmse_lost_mm``), the best classical estimator's RMSE (computed, not
assumed), and each neural row's ratio to it. Printed: per arm / rule the mean ± sd over seeds of the
ratio, and the paired difference to the first arm / to ``hold`` (per seed, then mean ± sd).

``beyond`` runs the model once per stream and applies every rule to the same forecasts (a memo of the
forward pass; the estimates are the estimator's own ``estimate``, clip and gate included). Cells are
cached as JSON under OUT (per task, eval set and estimator), so a rerun only scores what is new.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from tipcast.benchmark.tables import markdown
from tipcast.estimators import make_estimator
from tipcast.estimators.base import Estimator
from tipcast.estimators.neural import NeuralEstimator
from tipcast.io import write_json, write_text
from tipcast.kinematics import load_task, split_by_user
from tipcast.network.stream import ReceivedStream, frames_since_received
from tipcast.protocol.streams import fit_streams, make_streams

CLASSICAL = ("hold-last", "linear", "velocity", "damped-velocity", "kalman-cv", "kalman-ca")
CONDS = ("c1", "c2", "c3", "c4", "c5", "c6", "b1", "b2", "b3")


class _Memo(nn.Module):
    """The model's forward, computed once per distinct input (rules that differ only past the horizon
    share the forecasts); ``clear`` between streams keeps it small."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model, self.cache = model, {}

    def clear(self) -> None:
        self.cache.clear()

    def forward(self, x_enc: torch.Tensor, x_dec: torch.Tensor, err_enc: torch.Tensor | None = None
                ) -> torch.Tensor:
        h = hashlib.blake2b(digest_size=16)
        for x in (x_enc, x_dec, err_enc):
            if x is not None:
                h.update(np.ascontiguousarray(x.numpy()).tobytes())
        key = h.digest()
        if key not in self.cache:
            self.cache[key] = self.model(x_enc, x_dec, err_enc)
        return self.cache[key]


def lost_sse(streams: Sequence[ReceivedStream], ests: Sequence[Estimator], memo: _Memo | None = None
             ) -> tuple[np.ndarray, int]:
    """Squared error summed over the lost steps of ``streams`` per estimator, and the count of lost steps
    × 6 (the RMSE in mm is 1e3·sqrt(sse / n))."""
    sse, n = np.zeros(len(ests)), 0
    for s in streams:
        lost = frames_since_received(s.received) >= 1
        n += 6 * int(lost.sum())
        for i, e in enumerate(ests):
            sse[i] += float(((e.estimate(s) - s.truth)[lost] ** 2).sum())
        if memo is not None:
            memo.clear()
    return sse, n


def cached_cells(path: Path, ests_fn, data: tuple, eval_set: str, traces: int, memo: _Memo | None = None
                 ) -> dict:
    """{estimator: {condition: RMSE mm}} for the estimators ``ests_fn()`` builds, fitted on the training
    streams of ``data`` = (split, training streams), cached in ``path``."""
    if path.is_file():
        return json.loads(path.read_text())
    split, train = data
    ests = ests_fn()
    for e in ests:
        e.fit(train)
    out: dict[str, dict[str, float]] = {e.name: {} for e in ests}
    trials = getattr(split, eval_set)
    for c in CONDS:
        sse, n = lost_sse(make_streams(trials, c, range(traces)), ests, memo)
        for e, v in zip(ests, sse, strict=True):
            out[e.name][c] = 1e3 * float(np.sqrt(v / max(n, 1)))
        print(f"  {path.stem} {c}: " + ", ".join(f"{e.name} {out[e.name][c]:.3f}" for e in ests), flush=True)
    write_json(out, path)
    return out


def classical_cells(out: Path, task: str, data: tuple, eval_set: str, traces: int) -> dict:
    return cached_cells(out / f"{task}_{eval_set}_K{traces}_classical.json",
                        lambda: [make_estimator(n) for n in CLASSICAL], data, eval_set, traces)


def _ms(v: Sequence[float]) -> str:
    return f"{np.mean(v):.3f} ± {np.std(v):.3f}" if len(v) else "n/a"


def ratio_table(title: str, best: dict, rows: dict[str, list[dict]], ref: str) -> str:
    """Mean ± sd over seeds of each row's ratio, and its paired difference to row ``ref``."""
    lines = [["best classical (mm)", *(f"{best[c][0]:.3f} ({best[c][1]})" for c in CONDS)]]
    ratios = {name: [{c: r[c] / best[c][0] for c in CONDS} for r in runs] for name, runs in rows.items()}
    for name, rs in ratios.items():
        lines.append([f"{name} ({len(rs)} seeds)", *(_ms([r[c] for r in rs]) for c in CONDS)])
    for name, rs in ratios.items():
        if name != ref:
            lines.append([f"{name} − {ref} (paired)",
                          *(_ms([a[c] - b[c] for a, b in zip(rs, ratios[ref], strict=True)]) for c in CONDS)])
    means = {name: float(np.mean([[r[c] for c in CONDS] for r in rs])) for name, rs in ratios.items()}
    tail = "mean ratio over the conditions: " + ", ".join(f"{k} {v:.4f}" for k, v in means.items())
    return f"{title}\n\n" + markdown(["", *CONDS], lines) + "\n\n" + tail


def best_classical(cl: dict) -> dict:
    return {c: min((cl[n][c], n) for n in CLASSICAL) for c in CONDS}


def rules(taus: Sequence[float]) -> list[tuple[str, dict]]:
    return ([("hold", {"beyond_horizon": "hold"}), ("prior", {"beyond_horizon": "prior"})]
            + [(f"decay{t:g}", {"beyond_horizon": "decay", "beyond_tau": float(t)}) for t in taus])


def rule_label(params: dict) -> str:
    """The beyond-horizon rule of estimator parameters, as a name (``decay16``, ``hold``)."""
    rule = params["beyond_horizon"]
    return f"decay{params['beyond_tau']:g}" if rule == "decay" else rule


def cmd_beyond(a: argparse.Namespace, task: str, data: tuple) -> str:
    out = Path(a.out)
    cl = classical_cells(out, task, data, a.eval_set, a.traces)
    rs = rules([float(t) for t in a.taus.split(",") if t])
    per_rule: dict[str, list[dict]] = {name: [] for name, _ in rs}
    for run in a.runs.split(","):
        base = NeuralEstimator.from_checkpoint(run)
        memo = _Memo(base.model)

        def build(base=base, memo=memo) -> list[Estimator]:
            return [base.with_model(memo, name=name, **kw) for name, kw in rs]

        tag = f"{Path(run).parent.name}_{Path(run).name}"
        cells = cached_cells(out / f"{task}_{a.eval_set}_K{a.traces}_beyond_{tag}.json", build, data,
                             a.eval_set, a.traces, memo)
        for name, _ in rs:
            per_rule[name].append(cells[name])
    return ratio_table(f"{task}, {a.eval_set} users, K={a.traces}, runs {a.runs}: beyond-horizon rules, "
                       f"RMSE lost steps / best classical", best_classical(cl), per_rule, "hold")


def cmd_arms(a: argparse.Namespace, task: str, data: tuple) -> str:
    out = Path(a.out)
    cl = classical_cells(out, task, data, a.eval_set, a.traces)
    arms: dict[str, list[dict]] = {}
    kw = {} if a.beyond is None else {"beyond_horizon": a.beyond, "beyond_tau": a.beyond_tau}
    label = rule_label({**NeuralEstimator().get_params(), **kw})
    for spec in a.arm:
        name, _, runs = spec.partition("=")
        arms[name] = []
        for run in runs.split(","):
            tag = f"{Path(run).parent.name}_{Path(run).name}"
            swept = out / f"{task}_{a.eval_set}_K{a.traces}_beyond_{tag}.json"
            if swept.is_file() and label in json.loads(swept.read_text()):  # ``beyond`` scored this rule
                arms[name].append(json.loads(swept.read_text())[label])
                continue
            cells = cached_cells(out / f"{task}_{a.eval_set}_K{a.traces}_{label}_{tag}.json",
                                 lambda run=run: [NeuralEstimator.from_checkpoint(run, name="m", **kw)],
                                 data, a.eval_set, a.traces)
            arms[name].append(cells["m"])
    ref = a.arm[0].partition("=")[0]
    return ratio_table(f"{task}, {a.eval_set} users, K={a.traces}, beyond-horizon rule {label}: RMSE lost "
                       f"steps / best classical", best_classical(cl), arms, ref)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("beyond", "arms"):
        p = sub.add_parser(name)
        p.add_argument("--data", type=Path, required=True)
        p.add_argument("--tasks", default="Knot_Tying")
        p.add_argument("--eval-set", choices=("val", "test"), default="val")
        p.add_argument("--traces", type=int, default=5)
        p.add_argument("--out", type=Path, required=True)
        p.add_argument("--tag", default="", help="suffix of the table file OUT/<cmd>_<task>_<set><tag>.md")
    sub.choices["beyond"].add_argument("--runs", required=True, help="run directories, comma separated")
    sub.choices["beyond"].add_argument("--taus", default="4,8,16,32,64")
    sub.choices["arms"].add_argument("--arm", action="append", required=True, help="NAME=RUN,RUN,... (first: "
                                     "the reference)")
    sub.choices["arms"].add_argument("--beyond", choices=("hold", "prior", "decay"), default=None,
                                     help="beyond-horizon rule (default: the estimator's default)")
    sub.choices["arms"].add_argument("--beyond-tau", type=float, default=16.0)
    a = ap.parse_args()
    torch.set_num_threads(1)
    a.out.mkdir(parents=True, exist_ok=True)
    for task in [t for t in a.tasks.split(",") if t]:
        split = split_by_user(load_task(a.data, task))
        data = (split, fit_streams(split.train))
        text = (cmd_beyond if a.cmd == "beyond" else cmd_arms)(a, task, data)
        print(text + "\n", flush=True)
        write_text(text + "\n", a.out / f"{a.cmd}_{task}_{a.eval_set}{a.tag}.md")


if __name__ == "__main__":
    main()
