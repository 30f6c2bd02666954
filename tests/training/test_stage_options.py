"""The linear stage's options for long bursts: far taps (``linear_far``) and the history gate
(``linear_gate``): config round trip, the map they compute, their fit, checkpoints, step == batched
estimate, causality and export parity."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from tests.training.helpers import CFG, PRIOR, random_stream, short_trials, stats_for
from tests.training.test_linear_stage import _config as _tiny_config

from tipcast.estimators.neural import NeuralEstimator, TrainedNetwork
from tipcast.network.stream import ReceivedStream
from tipcast.neural.checkpoint import BEST, LAST, load_checkpoint, save_checkpoint
from tipcast.neural.features import MASK
from tipcast.neural.linear_stage import LinearStage, clean_history, stage_taps
from tipcast.neural.models import build_model
from tipcast.neural.windows import build_source
from tipcast.runtime.export import example_inputs, export_model, load_backend
from tipcast.training.config import TrainConfig
from tipcast.training.linear_stage import design_matrix, fit_linear_stage
from tipcast.training.trainer import train

torch.set_num_threads(1)
# a window of 12 ticks: the last 3 ticks plus taps 5 and 9 lags back, gate on the last 3 ticks
OPTS = {"linear_ticks": 3, "linear_far": [5, 9], "linear_gate": 3}


def _sources():
    trials = short_trials(4, T=300)
    stats = stats_for(trials[:3])
    rng = np.random.default_rng(0)
    train_src = [build_source([random_stream(t, rng, p_loss=0.25) for t in trials[:3]], PRIOR, stats, CFG)
                 for _ in range(2)]
    val = build_source([random_stream(trials[3], rng, p_loss=0.25) for _ in range(3)], PRIOR, stats, CFG)
    return train_src, val, stats


def _subset(src, sel):
    return replace(src, anchors=src.anchors[sel], stream_of=src.stream_of[sel], group_of=src.group_of[sel])


def _clean(src, ticks, stats):
    return clean_history(src.batch(np.arange(len(src)), PRIOR, stats)["x_enc"], ticks)


def test_config_round_trip_and_bad_values() -> None:
    cfg = TrainConfig.from_dict({"model": "gru", "model_params": OPTS, "features": CFG.model_dump()})
    again = TrainConfig.from_dict(cfg.to_dict())
    assert again == cfg and again.to_dict()["model_params"] == OPTS
    with pytest.raises(ValueError, match="need the linear stage"):
        TrainConfig.from_dict({"model_params": {"linear_ticks": 0, "linear_gate": 4}})
    with pytest.raises(ValueError, match="linear_gate"):
        TrainConfig.from_dict({"model_params": {"linear_gate": -1}})
    with pytest.raises(ValueError, match=r"linear_far: lags must lie in \[3, 11\].*\[12\]"):
        build_model("gru", CFG, {**OPTS, "linear_far": [5, 12]}, source="cfg.json")
    with pytest.raises(ValueError, match="cfg.json"):
        build_model("gru", CFG, {**OPTS, "linear_far": [2]}, source="cfg.json")  # inside the near taps
    with pytest.raises(ValueError, match="repeated"):
        build_model("gru", CFG, {**OPTS, "linear_far": [5, 5]})
    assert stage_taps(3, 12, [5, 9]) == [9, 10, 11, 6, 2]


def test_far_taps_compute_the_fitted_map_on_those_positions() -> None:
    train_src, val, stats = _sources()
    stage = LinearStage(3, CFG.c_in, CFG.horizon, far=(5, 9), seq_len=CFG.seq_len).double()
    taps = stage.tap_positions
    w, b, report = fit_linear_stage(train_src, val, PRIOR, stats, taps)
    assert w.shape == (CFG.horizon, 5 * CFG.c_in, 6) and report["n_ticks"] == [9, 10, 11, 6, 2]
    stage.load_solution(w, b)
    batch = val.batch(np.arange(len(val)), PRIOR, stats)
    want = np.einsum("nf,kfo->nko", design_matrix(batch, taps)[:, :-1], w) + b
    np.testing.assert_allclose(stage(torch.from_numpy(batch["x_enc"]).double()).numpy(), want, rtol=1e-9,
                               atol=1e-12)


def test_gated_fit_is_the_fit_on_each_kind_of_window() -> None:
    """gate=(G, clean) fits and chooses λ on exactly the windows of that kind (the benchmark's subsets)."""
    train_src, val, stats = _sources()
    cv = _clean(val, 3, stats)
    assert 0.1 < cv.mean() < 0.9  # both kinds of window are there
    for flag in (True, False):
        got = fit_linear_stage(train_src, val, PRIOR, stats, 3, gate=(3, flag))
        want = fit_linear_stage([_subset(s, _clean(s, 3, stats) == flag) for s in train_src],
                                _subset(val, cv == flag), PRIOR, stats, 3)
        np.testing.assert_allclose(got[0], want[0], rtol=1e-9, atol=1e-12)
        assert got[2]["lambda"] == want[2]["lambda"] and got[2]["gate"] == {"ticks": 3, "clean": flag}


def test_gated_stage_applies_each_map_to_its_windows() -> None:
    train_src, val, stats = _sources()
    stage = LinearStage(3, CFG.c_in, CFG.horizon, gate=3, seq_len=CFG.seq_len).double()
    holey = fit_linear_stage(train_src, val, PRIOR, stats, 3, gate=(3, False))
    clean = fit_linear_stage(train_src, val, PRIOR, stats, 3, gate=(3, True))
    with pytest.raises(ValueError, match="clean map"):
        stage.load_solution(holey[0], holey[1])
    stage.load_solution(holey[0], holey[1], clean=clean[:2])
    batch = val.batch(np.arange(len(val)), PRIOR, stats)
    X = design_matrix(batch, 3)[:, :-1]
    cv = clean_history(batch["x_enc"], 3)
    want = np.where(cv[:, None, None], np.einsum("nf,kfo->nko", X, clean[0]) + clean[1],
                    np.einsum("nf,kfo->nko", X, holey[0]) + holey[1])
    got = stage(torch.from_numpy(batch["x_enc"]).double()).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert not np.allclose(clean[0], holey[0])  # two different maps, so the gate matters


def _config(**kw) -> TrainConfig:
    """test_linear_stage's tiny training config, with this file's stage options on."""
    return _tiny_config(**{"model_params": {"d_model": 8, **OPTS}, **kw})


def test_trainer_fits_both_maps_and_the_checkpoint_keeps_them(tmp_path) -> None:
    trials = short_trials(3, T=250)
    train(_config(), trials[:2], trials[2:], tmp_path, resume=False, progress=False)
    ck = load_checkpoint(tmp_path / LAST)
    assert ck["model_params"]["linear_gate"] == 3 and ck["model_params"]["linear_far"] == [5, 9]
    assert ck["linear_stage"]["clean"]["gate"] == {"ticks": 3, "clean": True}
    for key in ("stage.weight", "stage.weight_clean"):
        assert ck["model_state"][key].abs().sum() > 0  # fitted, not the zero init
    est = NeuralEstimator.from_checkpoint(tmp_path / BEST)
    torch.testing.assert_close(est.model.stage.weight_clean, ck["model_state"]["stage.weight_clean"])
    assert est.model.stage.tap_positions == [9, 10, 11, 6, 2]
    # a checkpoint from before the options existed (no keys) loads with one ungated map
    plain = tmp_path / "plain"
    train(_config(model_params={"d_model": 8}), trials[:2], trials[2:], plain, resume=False, progress=False)
    old = load_checkpoint(plain / BEST)
    for key in ("linear_far", "linear_gate"):
        del old["model_params"][key]
    save_checkpoint(tmp_path / "old.pt", {k: v for k, v in old.items() if k != "format"})
    est_old = NeuralEstimator.from_checkpoint(tmp_path / "old.pt")
    assert est_old.model.stage.gate == 0 and not est_old.model.stage.far
    assert np.isfinite(est_old.estimate(random_stream(trials[2], np.random.default_rng(1)))).all()


def _estimator(params: dict) -> tuple[NeuralEstimator, list]:
    torch.manual_seed(0)
    trials = short_trials(2, T=200)
    model = build_model("gru", CFG, {"d_model": 16, **params})
    with torch.no_grad():
        for p in model.parameters():
            if torch.count_nonzero(p) == 0:
                torch.nn.init.normal_(p, std=0.5)
        for name, buf in model.stage.named_buffers():
            if buf.is_floating_point():
                buf.normal_(0.0, 0.05 if name.startswith("weight") else 0.2)
    est = NeuralEstimator.from_parts(TrainedNetwork(model, CFG, stats_for(trials), PRIOR),
                                     beyond_horizon="decay", beyond_tau=4.0)
    return est, trials


def _step_loop(est: NeuralEstimator, stream: ReceivedStream) -> np.ndarray:
    est.reset()
    f, r = stream.trial.frames, stream.received
    return np.stack([est.step(f[t] if r[t] else None, stream.features[t]) for t in range(len(stream))])


@pytest.mark.parametrize("params", [OPTS, {"linear_ticks": 3, "linear_gate": 4},
                                    {"linear_ticks": 3, "linear_far": [7]}])
def test_step_loop_equals_estimate_and_is_causal(params: dict) -> None:
    est, trials = _estimator(params)
    stream = random_stream(trials[0], np.random.default_rng(1), p_loss=0.3)
    stream.received[:] = np.random.default_rng(7).random(len(stream)) > 0.3  # isolated losses: holes
    stream.received[60:75] = False  # past the horizon too
    a = est.estimate(stream)
    np.testing.assert_allclose(_step_loop(est, stream), a, atol=1e-6, rtol=0)
    # both maps serve some forecasts here: the gate is open at some loss anchors and shut at others
    if params.get("linear_gate"):
        src = build_source([stream], est.prior, est.stats, CFG)
        open_ = _clean(src, params["linear_gate"], est.stats)
        assert open_.any() and not open_.all()
    rng = np.random.default_rng(2)
    for cut in (40, 101):
        received = stream.received.copy()
        received[cut + 1:] = rng.random(len(received) - cut - 1) < 0.5
        frames = stream.trial.frames.copy()
        frames[cut + 1:] += rng.normal(scale=0.01, size=frames[cut + 1:].shape)
        other = ReceivedStream(trial=replace(stream.trial, frames=frames), received=received,
                               features=stream.features)
        np.testing.assert_array_equal(est.estimate(other)[: cut + 1], a[: cut + 1])


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_export_parity_with_the_gate_open_and_shut(tmp_path, fmt: str) -> None:
    est, _ = _estimator(OPTS)
    model, stage = est.model.eval(), est.model.stage
    path = export_model(model, CFG, fmt, tmp_path / f"m.{fmt}")
    exported = load_backend(fmt, path)
    x_enc, x_dec, err = example_inputs(CFG, batch=6, seed=3)
    x_enc[:3, -3:, MASK] = 1.0  # the last 3 ticks arrived: the clean map
    x_enc[3:, -2, MASK] = 0.0  # a hole: the other map
    with torch.inference_mode():
        got, want = exported(x_enc, x_dec, err), model(x_enc, x_dec, err)
        x = x_enc[:, stage.tap_positions].reshape(6, -1)
        maps = {"clean": x @ stage.weight_clean + stage.bias_clean, "holey": x @ stage.weight + stage.bias}
        out = stage(x_enc).reshape(6, -1)
    torch.testing.assert_close(out[:3], maps["clean"][:3])
    torch.testing.assert_close(out[3:], maps["holey"][3:])
    assert float((maps["clean"] - maps["holey"]).abs().min()) > 0  # the gate changes the output
    assert float((got - want).abs().max()) <= 1e-5
