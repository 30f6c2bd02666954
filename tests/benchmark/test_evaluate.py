"""evaluate(): cells hold their estimates and hand-checkable numbers, saved predictions reproduce the JSON,
any task folder works, and the protocol's reference."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from tipcast.benchmark.evaluate import evaluate, metrics_from_predictions, save_predictions
from tipcast.cli.main import app
from tipcast.estimators import make_estimator
from tipcast.kinematics import load_task, split_by_user, synthetic_task
from tipcast.network import CONDITIONS
from tipcast.protocol.streams import fit_streams

runner = CliRunner()


def _same(a: object, b: object) -> bool:
    """Equal, with NaN == NaN (empty gap bins), through nested dicts and lists."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def _hold_last_by_hand(truth: np.ndarray, received: np.ndarray) -> np.ndarray:
    """Hold-last written as a loop, independently of the estimator's vectorised code (NaN before a packet)."""
    out = np.full_like(truth, np.nan)
    last = None
    for t in range(len(received)):
        if received[t]:
            last = truth[t]
        if last is not None:
            out[t] = last
    return out


def test_cells_hold_their_estimates_and_a_hand_computed_rmse():
    """The metrics of a cell are recomputed here with plain numpy from its own streams: RMSE (mm) over the
    lost steps after the first packet, both arms, all axes; loss rate and lost steps by counting."""
    split = split_by_user(synthetic_task(seed=1, trials_per_user=1))
    [cell] = evaluate(make_estimator("hold-last"), split, ["c4"], traces=2, progress=False)
    assert [(s.trial.name, s.seed) for s in cell.streams] == [(t.name, k) for t in split.test for k in (0, 1)]
    sq, n_lost, n_steps, n_dropped = 0.0, 0, 0, 0
    for s, est in zip(cell.streams, cell.estimates, strict=True):
        by_hand = _hold_last_by_hand(s.truth, s.received)
        scored = ~np.isnan(by_hand[:, 0])
        np.testing.assert_array_equal(est[scored], by_hand[scored])
        lost = scored & ~s.received
        sq += float(((1e3 * (by_hand[lost] - s.truth[lost])) ** 2).sum())
        n_lost += int(lost.sum())
        n_dropped += int((~s.received).sum())
        n_steps += len(s.received)
    m = cell.metrics
    assert n_lost > 100 and m["lost_steps"] == n_lost
    assert m["rmse_lost_mm"] == pytest.approx(math.sqrt(sq / (6 * n_lost)), rel=1e-12)
    assert m["loss_rate"] == pytest.approx(n_dropped / n_steps, rel=1e-12)
    assert m["trials"] == [t.name for t in split.test] and m["traces"] == 2


def test_saved_predictions_reproduce_the_json(tmp_path):
    preds, out = tmp_path / "preds", tmp_path / "out.json"
    res = runner.invoke(app, ["evaluate", "--estimators", "hold-last,damped-velocity", "--conditions",
                              "c3,b1", "--traces", "2", "--json", str(out), "--save-predictions", str(preds)])
    assert res.exit_code == 0, res.output
    assert "RMSE (mm) on lost steps" in res.output
    results = json.loads(out.read_text())["results"]
    assert [(r["estimator"], r["condition"]) for r in results] == [
        ("hold-last", "c3"), ("hold-last", "b1"), ("damped-velocity", "c3"), ("damped-velocity", "b1")]
    for key in ("estimator", "condition", "split", "rmse_lost_mm", "rmse_all_mm", "z_mse", "z_mae", "z_rmse",
                "r2_axis", "accuracy_axis", "loss_rate", "lost_steps", "rmse_by_gap"):
        assert key in results[0]
    files = sorted(p.name for p in preds.iterdir())
    n_test = len(results[0]["trials"])
    assert len(files) == 4 * n_test * 2 and all(f.endswith(".npz") for f in files)  # no tmp files left
    assert "hold-last__c3__Synthetic_E001__trace1.npz" in files
    with np.load(preds / "hold-last__c3__Synthetic_E001__trace1.npz") as z:
        T = len(z["received"])
        assert z["truth"].shape == z["estimate"].shape == (T, 6) and z["received"].dtype == bool
        assert (str(z["estimator"]), str(z["condition"]), int(z["trace"])) == ("hold-last", "c3", 1)
        # the file holds hold-last's estimate of that very stream (checked against the loop above)
        by_hand = _hold_last_by_hand(z["truth"], z["received"])
        scored = ~np.isnan(by_hand[:, 0])
        assert scored.sum() > T // 2
        np.testing.assert_array_equal(z["estimate"][scored], by_hand[scored])
    # the files alone give back the JSON's numbers (the file format loses nothing the metrics need)
    recomputed = metrics_from_predictions(preds)
    for r in results:
        again = recomputed[(r["estimator"], r["condition"])]
        for key, value in again.items():
            assert _same(r[key], value), f"{r['estimator']} {r['condition']} {key}: {r[key]} != {value}"


def test_save_predictions_is_a_separate_step(tmp_path):
    split = split_by_user(synthetic_task(seed=2, trials_per_user=1))
    cells = evaluate([make_estimator("hold-last"), make_estimator("velocity")], split, ["c2"], traces=1,
                     progress=False)
    assert not any(tmp_path.iterdir())  # evaluating writes nothing
    paths = save_predictions(tmp_path / "p", cells)
    assert sorted(p.name for p in paths) == sorted(
        f"{e}__c2__{t.name}__trace0.npz" for e in ("hold-last", "velocity") for t in split.test)
    for c in cells:
        again = metrics_from_predictions(tmp_path / "p")[(c.metrics["estimator"], "c2")]
        assert again["rmse_lost_mm"] == c.metrics["rmse_lost_mm"]


def test_another_task_folder_works_unchanged(tmp_path):
    """A fake Suturing tree in the original JIGSAWS layout, built from synthetic trials."""
    root = tmp_path / "jigsaws"
    kin = root / "Suturing" / "kinematics" / "AllGestures"
    kin.mkdir(parents=True)
    meta = []
    for trial in synthetic_task(seed=3, trials_per_user=1):
        name = trial.name.replace("Synthetic", "Suturing")
        np.savetxt(kin / f"{name}.txt", trial.frames[:600], fmt="%.17g", delimiter="  ")
        meta.append(f"{name}\tN\t13\t2\t2\t2\t2\t2\t3")
    (root / "Suturing" / "meta_file_Suturing.txt").write_text("\n".join(meta) + "\n")
    out = tmp_path / "out"
    res = runner.invoke(app, ["evaluate", "--data", str(root), "--task", "Suturing", "--estimators",
                              "hold-last,kalman-cv", "--conditions", "c2", "--traces", "1",
                              "--out", str(out)])
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "results.json").read_text())
    assert doc["task"] == "Suturing" and (out / "results.md").is_file()
    (hold, kalman) = doc["results"]
    assert hold["trials"] == ["Suturing_E001", "Suturing_I001"]
    assert 0 < kalman["rmse_lost_mm"] < hold["rmse_lost_mm"]  # smooth synthetic motion: the filter helps
    # the same through the Python API, with an already-fitted estimator (fit=False, e.g. a checkpoint)
    split = split_by_user(load_task(root, "Suturing"))
    fitted = make_estimator("hold-last").fit(fit_streams(split.train))
    [again] = evaluate(fitted, split, ["c2"], traces=1, fit=False, progress=False)
    assert again.metrics["rmse_lost_mm"] == pytest.approx(hold["rmse_lost_mm"], rel=1e-12)


def test_bad_arguments_are_clear_errors():
    split = split_by_user(synthetic_task(trials_per_user=1))
    with pytest.raises(ValueError, match="traces"):
        evaluate(make_estimator("hold-last"), split, ["c1"], traces=0)
    with pytest.raises(TypeError, match="Estimator"):
        evaluate(lambda: 3, split, ["c1"], traces=1, progress=False)
    res = runner.invoke(app, ["evaluate", "--estimators", "hold-last,nope", "--conditions", "c1"])
    assert res.exit_code == 2 and "nope" in res.stderr


# Issue 2, "Must show": RMSE mm on lost steps of the independent reference (knot tying, test users E and I,
# K = 5 traces per trial pooled). The bands: ±10 % on c1..c6, ±20 % on b1..b3.
REFERENCE = {
    "hold-last": {"c1": 0.50, "c3": 0.70, "b2": 5.09},
    "velocity": {"c1": 0.17, "c3": 0.25, "b2": 8.96},
    "damped-velocity": {"c1": 0.18, "c3": 0.27, "b2": 4.78},
}


@pytest.mark.jigsaws
def test_protocol_reproduces_the_reference(jigsaws_root):
    split = split_by_user(load_task(jigsaws_root, "Knot_Tying"))
    assert {t.user for t in split.test} == {"E", "I"}
    results = [c.metrics for c in evaluate([make_estimator(n) for n in REFERENCE], split, ["c1", "c3", "b2"],
                                           traces=5, progress=False)]
    for r in results:
        ref = REFERENCE[r["estimator"]][r["condition"]]
        band = 0.2 if r["condition"].startswith("b") else 0.1
        # the reference is printed to 0.01 mm: "0.25" is anything in [0.245, 0.255], then the band
        lo, hi = (ref - 0.005) * (1 - band), (ref + 0.005) * (1 + band)
        assert lo <= r["rmse_lost_mm"] <= hi, (r["estimator"], r["condition"], r["rmse_lost_mm"], ref)
        # measured loss rate within 2 percentage points of the analytic one
        assert abs(r["loss_rate"] - CONDITIONS[r["condition"]].loss_rate) <= 0.02
    damped = next(r for r in results if r["estimator"] == "damped-velocity")
    assert 6.0 <= damped["params"]["tau"] <= 11.0  # "≈ 8 here"
