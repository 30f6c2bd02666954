"""tc-style channel strings: tc's percent and time rules, defaults, and clear errors."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tipcast.network import BernoulliLoss, PeriodLossModel, TcParseError, parse_tc, resolve_condition


def test_state_full():
    spec = parse_tc("loss state 5% 30% 10% 20% 1%")
    T = spec.loss.transition
    assert T[0, 2] == pytest.approx(0.05) and T[2, 0] == pytest.approx(0.30)
    assert T[2, 1] == pytest.approx(0.10) and T[1, 2] == pytest.approx(0.20)
    assert T[0, 3] == pytest.approx(0.01)
    assert spec.delay is None and spec.deadline_s is None


def test_bare_numbers_are_percent_like_tc():
    """The trap: 'loss state 0.05 0.3 ...' means 0.05 %, 0.3 %, ... (tc's parse_percent)."""
    lit = parse_tc("loss state 0.05 0.3 0.1 0.2 0.01").loss.transition
    assert lit[0, 2] == pytest.approx(0.0005) and lit[2, 0] == pytest.approx(0.003)
    assert parse_tc("loss 10").loss.p == pytest.approx(0.10)


def test_state_defaults_follow_tc():
    """tc: only p13 given -> p31 = 1 - p13, p32 = 0, p23 = 1, p14 = 0 (a Bernoulli p13)."""
    m = parse_tc("loss state 10%").loss
    T = m.transition
    assert T[2, 0] == pytest.approx(0.9) and T[2, 1] == 0 and T[1, 2] == pytest.approx(1.0) and T[0, 3] == 0
    assert m.loss_rate == pytest.approx(0.10, rel=1e-6)
    assert m.mean_loss_run == pytest.approx(1 / 0.9, rel=1e-6)


def test_gemodel_and_defaults():
    m = parse_tc("loss gemodel 5% 30% 80% 1%").loss
    assert isinstance(m, PeriodLossModel)
    assert (m.p_gap_to_burst, m.p_burst_to_gap) == pytest.approx((0.05, 0.30))
    assert m.loss_in_burst == pytest.approx(0.80) and m.loss_in_gap == pytest.approx(0.01)
    d = parse_tc("loss gemodel 5%").loss  # r = 1 - p, 1-h = 100 %, 1-k = 0
    assert d.p_burst_to_gap == pytest.approx(0.95) and d.loss_in_burst == pytest.approx(1.0)
    assert d.loss_in_gap == 0


def test_random_and_plain_loss_and_delay():
    a, b = parse_tc("loss random 10%").loss, parse_tc("loss 10%").loss
    assert isinstance(a, BernoulliLoss) and a.p == b.p == pytest.approx(0.1)
    spec = parse_tc("loss 1% 25% delay 50ms 10ms 25% distribution normal deadline 80ms")
    assert spec.loss.correlation == pytest.approx(0.25)
    assert spec.delay.latency_s == pytest.approx(0.05) and spec.delay.jitter_s == pytest.approx(0.01)
    assert spec.delay.correlation == pytest.approx(0.25) and spec.delay.distribution == "normal"
    assert spec.deadline_s == pytest.approx(0.08)
    assert parse_tc("delay 2s 500").delay.jitter_s == pytest.approx(500e-6)  # bare time = microseconds


@pytest.mark.parametrize(("text", "match"), [
    ("loss state 5% abc", "unknown keyword 'abc'.*token 4"),
    ("loss state", "expected p13.*end of string"),
    ("loss state 120%", "between 0% and 100%.*token 3 '120%'"),
    ("loss state 5x", "percentage.*'5x'"),
    ("loss gemodel", "expected p"),
    ("loss", "expected 'random P'"),
    ("delay 50 parsecs", "unknown keyword 'parsecs'"),
    ("delay 50qs", "time like 50ms.*'50qs'"),
    ("delay 50ms 10ms distribution pareto", "distribution must be one of"),
    ("loss 5% loss 6%", "loss given twice"),
    ("", "empty"),
])
def test_errors_name_the_token(text, match):
    with pytest.raises(TcParseError, match=match):
        parse_tc(text)


def test_resolve_condition_errors():
    with pytest.raises(ValueError, match="unknown condition 'c9'"):
        resolve_condition("c9")
    with pytest.raises(ValueError, match="matrix P_B P_G"):
        resolve_condition("matrix 0.1")
    assert "50 %" in resolve_condition("matrix 0.1 0.3").warning


@pytest.mark.parametrize(("text", "match"), [
    ("   ", "empty"),
    ("netem", "neither loss nor delay"),
    ("deadline 80ms", "neither loss nor delay"),
    ("loss gemodel 5% 30% 80% 1% 5%", "unknown keyword '5%'"),
    ("loss state 5% 30% 10% 20% 96%", r"p13 \+ p14 = 101 % > 100 %.*token 2 'state'"),
    ("loss state 5% 80% 30%", r"p31 \+ p32 = 110 % > 100 %"),
    ("delay 1e999s", "finite time >= 0.*'1e999s'"),
    ("delay 5ms 1e400", "finite time"),
    ("loss 1e999%", "between 0% and 100%"),
    ("loss nan%", "expected 'random P'"),
    ("loss \u0661\u0660%", "expected 'random P'"),       # Arabic-Indic digits: float() would read 10
    ("delay \uff15ms", "time like 50ms"),                 # fullwidth 5
    ("loss 5% drop 6%", "loss given twice.*token 3 'drop'"),
    ("delay 5ms delay 6ms", r"delay given twice \(first at token 1\)"),
    ("delay 5ms 1ms deadline 1s deadline 2s", "deadline given twice"),
    ("delay 5ms 1ms distribution normal distribution uniform", "distribution given twice"),
    ("loss 5% distribution uniform", "'distribution' needs 'delay"),
    ("loss 5% deadline", "expected deadline time"),
    ("loss 5% deadline -1ms", "finite time >= 0"),
])
def test_every_bad_string_is_a_tc_parse_error(text, match):
    with pytest.raises(TcParseError, match=match):
        parse_tc(text)


def test_a_long_string_is_quoted_short():
    text = "loss 5% " + "x" * 10_000
    with pytest.raises(TcParseError) as info:
        parse_tc(text)
    assert len(str(info.value)) < 400 and "(10008 chars)" in str(info.value)


_VOCABULARY = ["loss", "drop", "random", "state", "gemodel", "delay", "distribution", "deadline", "netem",
               "uniform", "normal", "pareto", "5%", "0", "100%", "101%", "-1%", "50ms", "1s", "10us", "2",
               "1e999", "nan", "inf", "%", "ms", "0.5", "1e-9%", "\u0661", "", "\x00", "é"]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.sampled_from(_VOCABULARY), st.text(max_size=6)), max_size=12))
def test_fuzz_parse_tc_raises_only_tc_parse_error(words):
    """Whatever the string: a TcSpec, or one TcParseError with a one-line message, never another error."""
    text = " ".join(words)
    try:
        spec = parse_tc(text)
    except TcParseError as e:
        assert "\n" not in str(e) and str(e).startswith("netem string ")
        return
    assert spec.loss is not None or spec.delay is not None
    if spec.loss is not None:
        assert 0.0 <= spec.loss.loss_rate <= 1.0
    if spec.delay is not None:
        assert 0.0 <= spec.delay.latency_s < float("inf") and 0.0 <= spec.delay.jitter_s < float("inf")
