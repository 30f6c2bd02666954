"""The loopback demo over real UDP sockets, asserted only on what a loaded machine cannot change.

Wall-clock timing on a busy 2-core machine may make a packet late or a tick miss its deadline, so these
tests do not assert "the live run received exactly the offline mask". They assert what must hold whatever
the load: the live estimates equal the offline estimates of the receive pattern the live run actually had
(to float precision), every counter identity holds, every bad or foreign datagram is counted under a
reason, no forged position is ever used, and misses stay bounded.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from tipcast.runtime.demo import DemoConfig, failures, invariants, loopback_session

MAX_MISS_FRACTION = 0.2  # generous: only a broken loop (not a busy machine) misses a fifth of its ticks


def _check_live_run(s: dict) -> None:
    assert s["all_counters_add_up"], s["counters_add_up"]
    a = s["arrays"]
    np.testing.assert_allclose(a["estimate"], a["offline_same_pattern"], rtol=0, atol=1e-12)
    assert np.isfinite(s["arrays"]["estimate"]).all()
    assert s["deadline_misses"] <= MAX_MISS_FRACTION * s["ticks"]
    assert s["ticks_received_differently_from_offline"] <= MAX_MISS_FRACTION * s["ticks"]
    assert s["socket"]["rcvbuf_effective"] >= 1 << 20  # the large buffer was granted (read back)
    z = s["safety"]  # the bound and the governor ran live, as they would offline on the same pattern
    assert z["limit_violations"] == 0 and z["adaptive"] and 0.0 <= z["coverage_lost"] <= 1.0
    assert z["live_vs_same_pattern_radius_max_abs_mm"] == 0.0
    assert z["live_vs_same_pattern_command_max_abs_mm"] == 0.0
    assert sum(z["state_seconds"].values()) == pytest.approx(s["seconds"])
    assert "user C" in s["calibration"]


@pytest.mark.slow
@pytest.mark.parametrize("insecure", [False, True])
def test_demo_counts_every_bad_datagram_and_equals_offline(insecure: bool) -> None:
    s = loopback_session(condition="c4", config=DemoConfig(seconds=3.0, garbage_rate=40.0, insecure=insecure))
    p = s["packets"]
    assert s["authenticated"] == (not insecure)  # no key given: a fresh random one, unless insecure
    assert s["ticks"] == 90 and p["sent"] == 90 and p["lost_in_channel"] > 0
    _check_live_run(s)
    assert p["garbage_sent"] > 50 and p["foreign"] == 0
    if p["kernel_drops"] == 0:
        assert p["rejected"] == p["garbage_sent"]  # every bad datagram rejected, each under a reason
    if not insecure:
        assert p["genuine_lost_on_host"] == 0 and p["sequence_gaps"] == p["lost_in_channel"]


@pytest.mark.slow
def test_injected_unauthenticated_positions_are_counted_and_never_used() -> None:
    """A local process sprays well-formed unauthenticated packets 5 cm off at the patient's port."""
    injector: list[subprocess.Popen] = []

    def start_injector(address: tuple[str, int], _config: DemoConfig) -> None:
        injector.append(subprocess.Popen(
            [sys.executable, "-m", "tipcast.runtime.inject", "--port", str(address[1]), "--seconds", "4",
             "--rate", "1000", "--frames", "120"], stdout=subprocess.PIPE, text=True))

    try:
        s = loopback_session(condition="c3", config=DemoConfig(seconds=3.0), on_listen=start_injector)
        out, _ = injector[0].communicate(timeout=30)
    finally:
        for proc in injector:
            proc.kill()
            proc.wait(timeout=10)
    sent = int(__import__("json").loads(out)["sent"])
    p = s["packets"]
    _check_live_run(s)
    assert not s["failures"]  # foreign traffic does not fail the run
    assert 0 < p["foreign"] <= sent
    if p["kernel_drops"] == 0:  # then every foreign datagram was read: each one refused for its missing tag
        assert p["rejected_by_reason"] == {"missing_tag": p["foreign"]}
    received = s["arrays"]["received"]
    truth, est = s["arrays"]["truth"], s["arrays"]["estimate"]
    assert np.abs(est - truth)[received].max() < 1e-12  # a received tick used the genuine position
    assert s["rmse_all_mm"] <= 1.1 * s["offline_rmse_all_mm"] + 1e-3


def _live(**rx) -> dict:
    receiver = {"datagrams": 10, "on_time": 6, "late": 1, "rejected": 3, "kernel_drops": 0,
                "sequence_gaps": 3, **rx}
    return {"n_ticks": 10, "authenticated": True, "received": np.array([True] * 6 + [False] * 4),
            "surgeon": {"sent": 10}, "receiver": receiver,
            "network": {"dropped": 3, "delivered": 7, "undelivered_at_shutdown": 0, "garbage_sent": 2}}


def test_invariants_hold_with_foreign_traffic_and_catch_a_miscount() -> None:
    assert all(invariants(_live()).values())  # 10 read = 7 genuine + 2 own garbage + 1 foreign
    assert all(invariants(_live(datagrams=510, rejected=503)).values())  # 500 more foreign: still fine
    assert not all(invariants(_live(rejected=2)).values())  # a datagram counted nowhere
    assert not all(invariants(_live(datagrams=8, rejected=1)).values())  # fewer read than delivered
    assert not all(invariants(_live(on_time=5, datagrams=9, rejected=3)).values())  # genuine lost uncounted
    # ... unless the kernel says it dropped one
    ok = _live(on_time=5, datagrams=9, rejected=3, kernel_drops=1, sequence_gaps=4)
    ok["received"][5] = False
    assert all(invariants(ok).values())


def test_exit_status_reflects_the_surgeon_not_foreign_traffic() -> None:
    base = {"deadline_misses": 0, "surgeon": {"sent": 10}, "network": {}, "exit_codes": {"a": 0},
            "counters_add_up": {"x": True}}
    assert failures(base) == []
    assert failures({**base, "deadline_misses": 2}) == ["2 deadline misses"]
    assert failures({**base, "surgeon": {"error": "no report"}}) == ["surgeon process: no report"]
    assert failures({**base, "exit_codes": {"tipcast-network": -9}}) == ["tipcast-network exited with -9"]


def test_demo_config_refuses_contradictions() -> None:
    with pytest.raises(ValueError, match="contradict"):
        DemoConfig(key=b"k" * 16, insecure=True)
    with pytest.raises(ValueError, match="seconds"):
        DemoConfig(seconds=0)
    assert DemoConfig().with_session_key().key is not None  # authenticated by default
    assert DemoConfig().with_session_key().key != DemoConfig().with_session_key().key  # fresh each time
    assert DemoConfig(insecure=True).with_session_key().key is None


def test_cli_help_states_the_threat_model_and_refuses_bad_flags(tmp_path) -> None:
    from tipcast.cli.main import app

    runner = CliRunner()
    text = runner.invoke(app, ["demo", "--help"], terminal_width=200).output
    for word in ("Threat model", "integrity", "authenticity", "replay", "confidentiality",
                 "denial of service", "--insecure"):
        assert word in text, word
    key = tmp_path / "key"
    key.write_bytes(b"k" * 32)
    for args in (["--insecure", "--key", str(key)], ["--seconds", "0"], ["--port", "99999"],
                 ["--key", str(tmp_path / "missing")], ["--trial", "no_such_trial"], ["--condition", "c99"]):
        r = runner.invoke(app, ["demo", *args])
        assert r.exit_code == 2, (args, r.output)
        assert "Traceback" not in r.output, args
