"""The trainer: a tiny model overfits a tiny stream; checkpoints round-trip; resume continues."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from tests.training.helpers import CFG, PRIOR, overfit, random_stream, short_trials, stats_for

from tipcast.estimators.neural import NeuralEstimator, TrainedNetwork
from tipcast.neural.checkpoint import BEST, LAST, load_checkpoint, save_checkpoint
from tipcast.neural.features import FeatureConfig
from tipcast.neural.forecast import to_tensors
from tipcast.neural.models import build_model
from tipcast.neural.windows import build_source
from tipcast.training.config import TrainConfig
from tipcast.training.trainer import train

torch.set_num_threads(1)


def test_tiny_model_overfits_a_tiny_stream() -> None:
    torch.manual_seed(0)
    trials = short_trials(1, T=200)
    stream = random_stream(trials[0], np.random.default_rng(0), p_loss=0.5)
    stats = stats_for(trials)
    src = build_source([stream], PRIOR, stats, CFG)
    t = to_tensors(src.batch(np.arange(len(src)), PRIOR, stats))
    model = build_model("gru", CFG, {"d_model": 24, "n_layers": 1})
    first, last = overfit(model, t, steps=80)
    assert first > 0.1  # zero output = the prior: there is error to remove
    assert last < 0.3 * first, (first, last)


def _tiny_config(**kw) -> TrainConfig:
    base = dict(model="gru", model_params={"d_model": 8}, features=CFG.model_dump(), max_steps=4,
                eval_every=2, batch_size=16, warmup_steps=1, train_conditions=("c3", "b1"),
                val_conditions=("c3", "b1"), num_threads=1, patience=100)
    base.update(kw)
    return TrainConfig.from_dict(base)


@pytest.fixture(scope="module")
def tiny_split():
    trials = short_trials(3, T=250)
    return trials[:2], trials[2:]


def test_checkpoint_round_trip(tmp_path, tiny_split) -> None:
    train_trials, val_trials = tiny_split
    cfg = _tiny_config()
    res = train(cfg, train_trials, val_trials, tmp_path, resume=False, progress=False)
    assert (tmp_path / BEST).is_file() and (tmp_path / LAST).is_file()
    assert not list(tmp_path.glob("*.tmp*"))  # atomic writes leave no temporaries
    ck = torch.load(tmp_path / LAST, weights_only=True)  # plain data only: weights_only loading works
    assert TrainConfig.from_dict(ck["config"]) == cfg
    json.dumps(ck["config"]), json.dumps(ck["stats"]), json.dumps(ck["prior"])  # plain JSON-able dicts
    assert ck["step"] == res.steps == 4
    # the loaded estimator computes exactly what the saved model computes
    est = NeuralEstimator.from_checkpoint(tmp_path / LAST)
    model = build_model("gru", cfg.features, ck["model_params"])
    model.load_state_dict(ck["model_state"])
    est2 = NeuralEstimator.from_parts(TrainedNetwork(model, cfg.features, est.stats, est.prior))
    stream = random_stream(val_trials[0], np.random.default_rng(4))
    np.testing.assert_array_equal(est.estimate(stream), est2.estimate(stream))
    assert est.feature_config == cfg.features and est.name == "gru"


def test_resume_continues_from_saved_step(tmp_path, tiny_split) -> None:
    train_trials, val_trials = tiny_split
    train(_tiny_config(max_steps=4), train_trials, val_trials, tmp_path, resume=False, progress=False)
    res = train(_tiny_config(max_steps=6), train_trials, val_trials, tmp_path, resume=True, progress=False)
    assert res.steps == 6
    assert [h["step"] for h in res.history] == [2, 4, 6]
    ck = load_checkpoint(tmp_path / LAST)
    assert ck["step"] == 6 and ck["sched_state"]["last_epoch"] == 6


def test_load_rejects_foreign_files(tmp_path) -> None:
    torch.save({"weights": torch.zeros(1)}, tmp_path / "x.pt")
    with pytest.raises(ValueError, match="not a tipcast"):
        load_checkpoint(tmp_path / "x.pt")
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing")
    save_checkpoint(tmp_path / "partial.pt", {"a": 1})  # the format alone is not a checkpoint any more:
    with pytest.raises(ValueError, match="partial.pt: not a usable checkpoint: model_name: Field required"):
        load_checkpoint(tmp_path / "partial.pt")  # the keys every reader needs are validated (pydantic)


def test_config_files(tmp_path) -> None:
    (tmp_path / "c.toml").write_text('model = "lstm"\nlr = 0.002\n[features]\nhorizon = 40\n')
    cfg = TrainConfig.load(tmp_path / "c.toml")
    assert cfg.model == "lstm" and cfg.lr == 0.002 and cfg.features.horizon == 40
    (tmp_path / "c.json").write_text(json.dumps(cfg.to_dict()))
    assert TrainConfig.load(tmp_path / "c.json") == cfg
    (tmp_path / "bad.toml").write_text("lrr = 1\n")
    with pytest.raises(ValueError, match=r"bad.toml: invalid TrainConfig: lrr: unknown option"):
        TrainConfig.load(tmp_path / "bad.toml")


@pytest.mark.parametrize("text,field", [
    ("lr = -1.0", "lr"),
    ('schedule = "linear"', "schedule"),
    ("batch_size = 0", "batch_size"),
    ('val_conditions = ["c9"]', "val_conditions"),
    ('model = "bert"', "model"),
    ("model_params = { d_modle = 8 }", "d_modle"),
    ("model_params = { d_model = 30 }", "divisible"),  # informer: 4 heads
    ("model_params = { dropout = 1.0 }", "dropout"),
    ("objective = { alpha = -1.0 }", "alpha"),
    ("[features]\nseq_len = 8\nlabel_len = 9", "label_len"),
    ("[features]\nmaster = true", "features.master: unknown option"),
])
def test_bad_config_gives_one_line_naming_file_and_field(tmp_path, text: str, field: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text + "\n")
    with pytest.raises(ValueError) as e:
        TrainConfig.load(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{path}: ") and field in msg, msg


def test_one_set_of_defaults() -> None:
    """The Informer's config and the registry agree (they are one schema): the values every model used."""
    from tipcast.models.informer import InformerConfig
    from tipcast.models.params import Shared
    from tipcast.neural.registry import model_params

    p = model_params("informer")
    assert (p["d_model"], p["n_heads"], p["dropout"], p["d_ff"]) == (48, 4, 0.0, 96)
    cfg = InformerConfig()
    own = [k for k in p if k not in Shared.model_fields]  # the linear stage's are every model's, not its
    assert {k: getattr(cfg, k) for k in own} == {k: p[k] for k in own}
    assert TrainConfig().features == FeatureConfig()


def test_projection_and_objective_terms_train_and_load(tmp_path, tiny_split) -> None:
    """projection=True trains through the projection layer; the loaded estimator applies it too."""
    train_trials, val_trials = tiny_split
    cfg = _tiny_config(projection=True, objective={"alpha": 1e-3, "gamma": 1e-6, "w_sync": 1.0})
    train(cfg, train_trials, val_trials, tmp_path, resume=False, progress=False)
    ck = load_checkpoint(tmp_path / LAST)
    assert set(ck["projection"]) == {"box_lo", "box_hi", "eps_sync"}
    est = NeuralEstimator.from_checkpoint(tmp_path / LAST)
    assert est._proj is not None
    stream = random_stream(val_trials[0], np.random.default_rng(5))
    a = est.estimate(stream)
    est.reset()
    f = stream.trial.frames
    b = np.stack([est.step(f[t] if stream.received[t] else None, stream.features[t]) for t in range(len(f))])
    np.testing.assert_allclose(a, b, atol=1e-6, rtol=0)
    # every forecast respects the step limit from its anchor on
    eps = np.asarray(ck["projection"]["eps_sync"])
    lost = ~stream.received
    lost[: np.argmax(stream.received)] = False
    assert (np.abs(np.diff(a, axis=0))[lost[1:]] <= eps + 1e-9).all()


def test_checkpoint_from_before_master_channels_loads(tmp_path, tiny_split) -> None:
    """A checkpoint whose config has no ``master_features`` key (and stats without master fields) was
    trained without master channels: it loads as such and runs."""
    train_trials, val_trials = tiny_split
    cfg = _tiny_config()
    train(cfg.with_overrides(features={**cfg.to_dict()["features"], "master_features": False}),
          train_trials, val_trials, tmp_path, resume=False, progress=False)
    ck = torch.load(tmp_path / BEST, weights_only=True)
    del ck["config"]["features"]["master_features"]
    for k in ("mpos_scale", "mvel_mean", "mvel_std"):
        del ck["stats"][k]
    save_checkpoint(tmp_path / "old.pt", {k: v for k, v in ck.items() if k != "format"})
    est = NeuralEstimator.from_checkpoint(tmp_path / "old.pt")
    assert not est.feature_config.master_features and est.feature_config.c_in == 18
    stream = random_stream(val_trials[0], np.random.default_rng(4))
    assert np.isfinite(est.estimate(stream)).all()


class _KilledError(Exception):
    """Stands for kill -9 right after a checkpoint: nothing after the write runs."""


def test_killed_and_resumed_run_gives_bit_identical_weights(tmp_path, tiny_split) -> None:
    # dropout: the torch RNG matters; eval_every 3 does not divide the epoch: the kill lands mid-epoch
    train_trials, val_trials = tiny_split
    cfg = _tiny_config(model_params={"d_model": 8, "dropout": 0.3}, max_steps=14, eval_every=3,
                       batch_size=8, train_conditions=("c3",), val_conditions=("c3",), linear_traces=1)
    ref = train(cfg, train_trials, val_trials, tmp_path / "ref", resume=False, progress=False)

    def kill_at_6(step: int, score: float) -> None:
        if step == 6:
            raise _KilledError

    with pytest.raises(_KilledError):
        train(cfg, train_trials, val_trials, tmp_path / "run", resume=False, progress=False,
              on_checkpoint=kill_at_6)
    killed = load_checkpoint(tmp_path / "run" / LAST)
    assert killed["step"] == 6 and killed["batch"] != 0, "the kill should land mid-epoch"
    res = train(cfg, train_trials, val_trials, tmp_path / "run", resume=True, progress=False)
    assert res.steps == ref.steps == 14 and res.stopped_by == ref.stopped_by == "steps"
    a, b = load_checkpoint(tmp_path / "ref" / LAST), load_checkpoint(tmp_path / "run" / LAST)
    assert a["model_state"].keys() == b["model_state"].keys()
    for k in a["model_state"]:
        assert torch.equal(a["model_state"][k], b["model_state"][k]), k
    assert [h["score"] for h in res.history] == [h["score"] for h in ref.history]


def test_time_cap_is_recorded(tmp_path, tiny_split) -> None:
    train_trials, val_trials = tiny_split
    cfg = _tiny_config(max_minutes=1e-9, max_steps=50, model_params={"d_model": 8, "linear_ticks": 0})
    res = train(cfg, train_trials, val_trials, tmp_path,
                resume=False, progress=False)
    assert res.steps == 1 and res.stopped_by == "time" and res.history[-1]["stopped_by"] == "time"
    assert load_checkpoint(tmp_path / LAST)["stopped_by"] == "time"
