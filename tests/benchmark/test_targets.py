"""The targets table reads its verdicts off the result files: a value across a threshold flips its row."""

from __future__ import annotations

import json
from pathlib import Path

from tipcast.benchmark.targets import CONDITIONS, ISSUE12_KT_INFORMER, SOURCES, target_rows


def _write(root: Path, rel: str, payload: dict) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload))


def _results(root: Path, coverage: float = 95.0, b1_np: float = 0.99) -> Path:
    """A docs/results tree with every file the table reads, every target met unless the arguments say not."""
    ests = ("damped-velocity", "informer", "combined")
    cov = [{"estimator": e, "condition": c, "coverage_lost_pct": coverage if c == "b2" else 95.0,
            "radius_over_oracle": 0.95} for e in ests for c in CONDITIONS]
    gov = [{"estimator": e, "condition": c, "limit_violations": 0.0, "cmd_max_step_mm": 3.9,
            "truth_step_p999_mm": 4.0, "cmd_over_raw": 1.02} for e in ests for c in CONDITIONS]
    kt = [{"estimator": "combined", **{c: 0.80 if c in ("c1", "c2") else min(x + 0.005, 0.92)
                                       for c, x in ISSUE12_KT_INFORMER.items()}}]
    np_ = [{"estimator": "combined", **{c: b1_np if c == "b1" else 0.88 for c in CONDITIONS}}]
    lat = {"command": "tipcast bench-latency", "rows": [{"estimate_latency": {"all": {"p99_us": 300.0}}}]}
    payloads = [{"rows": cov}, {"rows": gov}, {"rows": kt}, {"rows": cov}, {"rows": np_}, lat]
    for rel, payload in zip(SOURCES, payloads, strict=True):
        _write(root, rel, payload)
    return root


def _verdicts(root: Path) -> dict[str, str]:
    return {f"{issue} {target}": verdict for issue, target, _, verdict in target_rows(root)}


def test_every_target_met_when_every_file_says_so(tmp_path: Path) -> None:
    v = _verdicts(_results(tmp_path))
    assert len(v) == 15 and set(v.values()) == {"met"}, v


def test_a_b2_coverage_below_the_band_and_a_needle_passing_b1_above_one_are_misses(tmp_path: Path) -> None:
    v = _verdicts(_results(tmp_path, coverage=93.9, b1_np=1.004))
    missed = sorted(k for k, x in v.items() if x != "met")
    assert any("Knot_Tying: coverage" in k and "informer" in k for k in missed), missed
    assert any("1.00 × the best classical everywhere" in k for k in missed), missed
    # 93.9 % is inside the Needle_Passing floor of 93 %: that row stays met
    assert all(x == "met" for k, x in v.items() if k.startswith("11 Needle_Passing")), v
    assert len(missed) == 3, missed  # two bounded estimators on Knot_Tying, and b1 on Needle_Passing
