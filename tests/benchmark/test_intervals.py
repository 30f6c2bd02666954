"""The error bound and the governor in offline evaluation (issue 11 item 3): the new columns, a coverage
counted by hand, no limit broken, nothing changed without them, and the calibration file."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from tipcast.benchmark.evaluate import Safety, evaluate, report_markdown
from tipcast.estimators import make_estimator
from tipcast.kinematics import split_by_user, synthetic_task
from tipcast.network.stream import frames_since_received
from tipcast.protocol.streams import fit_streams
from tipcast.safety import ConformalBound, Limits
from tipcast.safety.calibration import (
    CALIBRATION_FILE,
    calibrate_bound,
    checkpoint_calibration,
    load_calibration,
    save_calibration,
)

torch.set_num_threads(1)

INTERVAL_KEYS = ("coverage_lost", "radius_mean_mm", "oracle_radius_mm")
GOVERNOR_KEYS = ("cmd_rmse_lost_mm", "cmd_rmse_all_mm", "cmd_max_step_mm", "truth_step_p999_mm",
                 "limit_violations", "held_fraction", "lost_over_5mm")


@pytest.fixture(scope="module")
def split():
    return split_by_user(synthetic_task(seed=2, trials_per_user=1))


@pytest.fixture(scope="module")
def fitted(split):
    dv = make_estimator("damped-velocity").fit(fit_streams(split.train))
    return dv, calibrate_bound(dv, split)


@pytest.fixture(scope="module")
def cells(split, fitted):
    dv, bound = fitted
    safety = Safety(governor=True, preset={id(dv): bound})
    return evaluate(dv, split, ["c3", "b2"], traces=2, fit=False, progress=False, safety=safety)


def test_columns_exist_and_are_in_range(cells):
    for cell in cells:
        m = cell.metrics
        assert 0.0 <= m["coverage_lost"] <= 1.0
        assert 0.0 <= m["held_fraction"] <= 1.0 and 0.0 <= m["lost_over_5mm"] <= 1.0
        for k in INTERVAL_KEYS + GOVERNOR_KEYS:
            assert math.isfinite(m[k]), k
        assert m["radius_mean_mm"] > 0 and m["oracle_radius_mm"] > 0
    table = report_markdown([c.metrics for c in cells])
    assert "coverage lost %" in table and "violations" in table


def test_coverage_is_a_count_by_hand(cells, fitted):
    """Re-step a fresh copy of the calibrated bound through the cell's streams (trace 0's trials first, as a
    receiver running on meets them) and count the lost (step, arm) pairs inside the radius."""
    dv, bound = fitted
    cell = cells[1]  # b2: long outages
    b = ConformalBound.from_dict(bound.to_dict())
    assert b.feedback == "own"  # the default: the online update checks damped velocity's own shadows
    order = sorted(range(len(cell.streams)), key=lambda i: (cell.streams[i].seed, i))
    inside = total = 0
    rad_sum = 0.0
    for i in order:
        s, est = cell.streams[i], cell.estimates[i]
        tables = dv.lost_tables(s, b.reference.horizon)
        b.reset()
        for t in range(len(s)):
            frame = s.trial.frames[t] if s.received[t] else None
            r = b.step(frame, est[t], None if frame is None else tables[t])
            if frames_since_received(s.received)[t] >= 1:
                for arm in (0, 1):
                    err = np.linalg.norm(est[t, 3 * arm:3 * arm + 3] - s.truth[t, 3 * arm:3 * arm + 3])
                    inside += int(err <= r[arm])
                    total += 1
                    rad_sum += r[arm]
    assert total > 0
    assert cell.metrics["coverage_lost"] == pytest.approx(inside / total, abs=1e-12)
    assert cell.metrics["radius_mean_mm"] == pytest.approx(1e3 * rad_sum / total, rel=1e-9)


def test_governor_breaks_no_limit(cells, split):
    limits = Limits.from_trials(split.train)
    for cell in cells:
        assert cell.metrics["limit_violations"] == 0
        assert cell.metrics["cmd_max_step_mm"] <= 1e3 * limits.step.max() + 1e-9


def test_without_flags_nothing_changes(split, fitted, cells):
    """The old code path (no ``safety``) gives the same metrics, with no new key; new keys are only added."""
    dv, _ = fitted
    old = evaluate(dv, split, ["c3", "b2"], traces=2, fit=False, progress=False)
    for o, n in zip(old, cells, strict=True):
        assert not set(INTERVAL_KEYS + GOVERNOR_KEYS) & set(o.metrics)
        assert json.dumps({k: n.metrics[k] for k in o.metrics}) == json.dumps(o.metrics)
        assert list(n.metrics)[:len(o.metrics) - 4] == list(o.metrics)[:len(o.metrics) - 4]
    assert "coverage" not in report_markdown([c.metrics for c in old])


def test_calibration_file_round_trips_and_is_used(tmp_path, split, fitted):
    dv, bound = fitted
    save_calibration(tmp_path / CALIBRATION_FILE, bound, "synthetic", split)
    loaded, meta = load_calibration(tmp_path / CALIBRATION_FILE)
    assert loaded.to_dict() == bound.to_dict()
    assert meta["calibration_users"] == list(split.users.val) and meta["seeds"] == list(range(100, 105))
    from_ck = checkpoint_calibration(tmp_path / "best.pt")  # a .pt path finds the file beside it
    assert from_ck is not None and from_ck.to_dict() == bound.to_dict()
    # used: a preset whose quantiles are doubled doubles every lost-step radius (the online update off)
    wide = ConformalBound.from_dict({**bound.to_dict(), "gamma": 0.0,
                                     "quantiles": [2 * q for q in bound.quantiles]})
    narrow = ConformalBound.from_dict({**bound.to_dict(), "gamma": 0.0})
    r = [evaluate(dv, split, ["c3"], traces=1, fit=False, progress=False,
                  safety=Safety(preset={id(dv): b}))[0].metrics["radius_mean_mm"] for b in (narrow, wide)]
    assert r[1] == pytest.approx(2 * r[0], rel=1e-9)
    # a preset at another level is not used: recalibrated at the level asked for
    assert Safety(alpha=0.1, preset={id(dv): bound}).bound_for(dv, split).alpha == 0.1


def test_bad_calibration_file_is_one_clear_error(tmp_path, capsys):
    path = tmp_path / CALIBRATION_FILE
    path.write_text('{"format": "something else"}')
    with pytest.raises(ValueError, match=CALIBRATION_FILE):
        load_calibration(path)
    with pytest.raises(ValueError, match=CALIBRATION_FILE):  # beside a checkpoint: the same error
        checkpoint_calibration(tmp_path / "best.pt")
    (tmp_path / "none").mkdir()
    assert checkpoint_calibration(tmp_path / "none") is None  # absent: calibrated on the fly, said once
    assert "calibrating its bound on the fly" in capsys.readouterr().err
