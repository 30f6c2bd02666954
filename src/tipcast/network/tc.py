"""Parse tc-netem-style channel strings: ``loss state 5% 30% 10% 20% 1% delay 50ms 10ms``.

Accepted, as tc (iproute2 ``q_netem.c``) reads them:
- ``loss [random] P [CORR]`` (also ``drop``): Bernoulli, netem correlation optional;
- ``loss state p13 [p31 [p32 [p23 [p14]]]]``: tc's defaults when fewer are given are
  p31 = 1 - p13, p32 = 0, p23 = 1, p14 = 0 (so ``loss state 10%`` is a Bernoulli 10 %);
- ``loss gemodel p [r [1-h [1-k]]]``: defaults r = 1 - p, 1-h = 100 % (every Bad packet lost), 1-k = 0;
- ``delay TIME [JITTER [CORR]]`` and ``distribution uniform|normal``;
- tipcast's own extension (not tc): ``deadline TIME``, the playout deadline after which a packet is late.

Percentages: a bare number is a percentage, exactly as in tc: ``loss state 0.05`` means 0.05 %, not 5 %.
Times: ``s``/``sec``, ``ms``/``msec``, ``us``/``usec``; a bare number is microseconds (as tc's get_time).

Stricter than tc, on purpose: every problem is one ``TcParseError`` (one line, naming the token), numbers
are ASCII digits only, times must be finite, and a keyword given twice is an error (tc keeps the last).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from tipcast.network.conditions import netem_4state, netem_gemodel
from tipcast.network.delay import DISTRIBUTIONS, DelayConfig
from tipcast.network.loss import BernoulliLoss, LossModel

# ASCII only: '\d' alone would also take '١٠' (and float() would read it as 10).
_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?", re.ASCII)
_SHOWN = 120  # characters of the string quoted in an error message
_TIME_UNITS = {"s": 1.0, "sec": 1.0, "secs": 1.0, "ms": 1e-3, "msec": 1e-3, "msecs": 1e-3,
               "us": 1e-6, "usec": 1e-6, "usecs": 1e-6, "": 1e-6}


def _quote(token: str) -> str:
    """A token as quoted in a message: repr (one line), cut to 40 characters."""
    return repr(token) if len(token) <= 40 else repr(token[:40]) + "..."


class TcParseError(ValueError):
    """A tc-style string that cannot be read; the message names the token and its position."""


@dataclass(frozen=True)
class TcSpec:
    """What a tc-style string configures."""

    loss: LossModel | None
    delay: DelayConfig | None
    deadline_s: float | None


class _Tokens:
    def __init__(self, text: str) -> None:
        self.text = text
        self.items = text.split()
        self.i = 0
        # the string as quoted in messages: repr keeps it on one line, the cut keeps the line short
        self.shown = repr(text) if len(text) <= _SHOWN else repr(text[:_SHOWN]) + f"... ({len(text)} chars)"

    def error(self, msg: str, at: int | None = None) -> TcParseError:
        at = self.i if at is None else at
        where = f"token {at + 1} {_quote(self.items[at])}" if at < len(self.items) else "end of string"
        return TcParseError(f"netem string {self.shown}: {msg} (at {where})")

    def done(self) -> bool:
        return self.i >= len(self.items)

    def peek(self) -> str | None:
        return None if self.done() else self.items[self.i]

    def next(self, what: str) -> str:
        if self.done():
            raise self.error(f"expected {what}")
        tok = self.items[self.i]
        self.i += 1
        return tok

    def next_is_number(self) -> bool:
        tok = self.peek()
        return tok is not None and bool(_NUMBER.match(tok))


def parse_percent(tok: str, tokens: _Tokens, what: str) -> float:
    """'5%' or '5' -> 0.05 (tc's parse_percent: bare numbers are percent too)."""
    at = tokens.i - 1
    m = _NUMBER.match(tok)
    if not m or tok[m.end():] not in ("", "%"):
        raise tokens.error(f"{what} must be a percentage like 5% (bare numbers are percent, as in tc), "
                           f"got {_quote(tok)}", at)
    value = float(m.group(0)) / 100.0
    if not 0.0 <= value <= 1.0:
        raise tokens.error(f"{what} must be between 0% and 100%, got {_quote(tok)}", at)
    return value


def parse_time(tok: str, tokens: _Tokens, what: str) -> float:
    """'50ms' -> 0.05 s (tc's get_time: a bare number is microseconds)."""
    at = tokens.i - 1
    m = _NUMBER.match(tok)
    unit = tok[m.end():] if m else None
    if not m or unit not in _TIME_UNITS:
        raise tokens.error(f"{what} must be a time like 50ms, 1s or 500us, got {_quote(tok)}", at)
    value = float(m.group(0)) * _TIME_UNITS[unit]
    if not 0 <= value < math.inf:
        raise tokens.error(f"{what} must be a finite time >= 0, got {_quote(tok)}", at)
    return value


def _parse_state(t: _Tokens) -> LossModel:
    p13 = parse_percent(t.next("p13"), t, "loss state p13")
    p = {"p31": 1.0 - p13, "p32": 0.0, "p23": 1.0, "p14": 0.0}  # tc's defaults
    for name in ("p31", "p32", "p23", "p14"):
        if not t.next_is_number():
            break
        p[name] = parse_percent(t.next(name), t, f"loss state {name}")
    return netem_4state(p13, p["p31"], p["p32"], p["p23"], p["p14"])


def _parse_gemodel(t: _Tokens) -> LossModel:
    pp = parse_percent(t.next("p"), t, "loss gemodel p")
    g = {"r": 1.0 - pp, "1-h": 1.0, "1-k": 0.0}  # tc's defaults (tc sends h = 0, i.e. 1-h = 100 %)
    for name in ("r", "1-h", "1-k"):
        if not t.next_is_number():
            break
        g[name] = parse_percent(t.next(name), t, f"loss gemodel {name}")
    return netem_gemodel(pp, g["r"], g["1-h"], g["1-k"])


def _parse_random(t: _Tokens) -> LossModel:
    if not t.next_is_number():
        raise t.error("expected 'random P', 'state p13 ...', 'gemodel p ...' or a percentage after 'loss'")
    prob = parse_percent(t.next("loss probability"), t, "loss probability")
    corr = parse_percent(t.next("correlation"), t, "loss correlation") if t.next_is_number() else 0.0
    return BernoulliLoss(prob, correlation=corr, netem_exact=True)


_LOSS_KINDS = {"state": _parse_state, "gemodel": _parse_gemodel, "random": _parse_random}


@dataclass
class _Settings:
    """What the keywords of one string have set so far (None: not given)."""

    loss: LossModel | None = None
    delay: tuple[float, float, float] | None = None  # latency, jitter, correlation
    distribution: str | None = None
    deadline_s: float | None = None


def _loss(t: _Tokens, s: _Settings) -> None:
    at = t.i
    kind = t.peek()
    parse = _LOSS_KINDS.get(kind or "")
    if parse is not None:
        t.next(kind or "")
    try:
        s.loss = (parse or _parse_random)(t)
    except TcParseError:
        raise
    except ValueError as e:  # a model's own range check (e.g. p13 + p14 > 100 %)
        raise t.error(str(e), at) from None


def _delay(t: _Tokens, s: _Settings) -> None:
    latency = parse_time(t.next("delay time"), t, "delay")
    jitter = corr = 0.0
    if t.next_is_number():
        jitter = parse_time(t.next("jitter"), t, "jitter")
        if t.next_is_number():
            corr = parse_percent(t.next("delay correlation"), t, "delay correlation")
    s.delay = (latency, jitter, corr)


def _distribution(t: _Tokens, s: _Settings) -> None:
    s.distribution = t.next("distribution name")
    if s.distribution not in DISTRIBUTIONS:
        raise t.error(f"distribution must be one of {', '.join(DISTRIBUTIONS)} "
                      f"(netem's pareto tables are not supported), got {_quote(s.distribution)}", t.i - 1)


def _deadline(t: _Tokens, s: _Settings) -> None:
    s.deadline_s = parse_time(t.next("deadline time"), t, "deadline")


_KEYWORDS = {"loss": _loss, "drop": _loss, "delay": _delay, "distribution": _distribution,
             "deadline": _deadline}


def _spec(t: _Tokens, s: _Settings) -> TcSpec:
    if s.delay is None and s.distribution is not None:
        raise TcParseError(f"netem string {t.shown}: 'distribution' needs 'delay TIME JITTER'")
    if s.loss is None and s.delay is None:
        raise TcParseError(f"netem string {t.shown} configures neither loss nor delay")
    delay = None if s.delay is None else DelayConfig(*s.delay, s.distribution or "uniform")
    return TcSpec(loss=s.loss, delay=delay, deadline_s=s.deadline_s)


def parse_tc(text: str) -> TcSpec:
    """Read a tc-netem-style string (see the module docstring).

    Every problem, whatever the string, is one ``TcParseError`` naming the token (a keyword given twice
    too: tc would silently keep the last one, which hides a typo).
    """
    t = _Tokens(text)
    if t.done():
        raise TcParseError(f"netem string {t.shown} is empty; expected e.g. 'loss state 5% 30% 10% 20% 1%'")
    if t.peek() == "netem":  # tolerate a copied "... root netem loss ..."
        t.next("netem")
    settings = _Settings()
    first: dict[str, int] = {}  # keyword -> index of the token that gave it
    while not t.done():
        at = t.i
        key = t.next("keyword")
        handler = _KEYWORDS.get(key)
        if handler is None:
            raise t.error(f"unknown keyword {_quote(key)}; "
                          "expected loss, delay, distribution or deadline", at)
        name = "loss" if key == "drop" else key
        if name in first:
            raise t.error(f"{name} given twice (first at token {first[name] + 1})", at)
        first[name] = at
        handler(t, settings)
    return _spec(t, settings)
