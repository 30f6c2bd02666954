"""scikit-learn's estimator contract, checked with scikit-learn itself on every registered estimator.

Every name in ``ESTIMATORS``, ``combined`` (over the classical candidates, and around a neural network) and
a ``NeuralEstimator``: ``sklearn.base.clone`` gives an unfitted copy with equal parameters (clone itself
refuses a constructor that changes what it stores), ``get_params(deep=True)`` / nested ``set_params``, and
these ``sklearn.utils.estimator_checks`` checks, which need no data:

- ``check_no_attributes_set_in_init``: ``__init__`` stores its arguments, nothing public beside them;
- ``check_get_params_invariance``: ``get_params(deep=False)`` is a subset of ``get_params(deep=True)``;
- ``check_set_params``: ``set_params`` round-trips, and a refused value leaves every parameter as it was
  (validated at construction, not in ``fit`` as scikit-learn suggests: see the test);
- ``check_parameters_default_constructible``: defaults are plain values (None, str, numbers, tuples) and
  the constructor keeps them.

The other checks (``check_estimator`` / ``parametrize_with_checks``: dtypes, NaN/inf input, sparse input,
``n_features_in_``, sample weights, ``predict`` / ``score``, pickling after ``fit(X, y)``, idempotent fits,
...) do not apply: they all call ``fit(X, y)`` on a 2-D array and a target, and these are sequence
estimators, fitted on whole received streams (``ReceivedStream``: trial frames, loss mask, network
features) and queried causally tick by tick; there is no (X, y) to give them. What those checks guard is
checked here on streams instead: ``fit`` never changes a parameter (``check_dont_overwrite_parameters`` /
``check_estimators_overwrite_params``), what ``fit`` adds is fitted (trailing ``_``) or private, a refit
clone estimates exactly as the original, and a fitted estimator survives pickling with the same estimates.
"""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest
import torch
from sklearn.base import clone
from sklearn.utils.estimator_checks import (
    check_get_params_invariance,
    check_no_attributes_set_in_init,
    check_parameters_default_constructible,
    check_set_params,
)
from tests.estimators.test_combined import _neural
from tests.training.helpers import random_stream, short_trials

from tipcast.estimators import ESTIMATORS, NAMES, make_estimator
from tipcast.estimators.neural import NeuralEstimator

torch.set_num_threads(1)
KINDS = [*ESTIMATORS, "combined", "combined-neural", "neural"]
#: per-stream live state ``reset`` (called by ``fit``) starts: public by design (the live loop reads it),
#: neither a parameter nor fitted
STREAM_STATE = {"last_rejected", "forwards"}


def _make(kind: str):
    if kind == "combined-neural":
        return make_estimator("combined", neural=_neural(), k_max_s=8 / 30, shadow_every_s=4 / 30)
    if kind == "neural":
        return NeuralEstimator(network=_neural().network, beyond_horizon="decay", beyond_tau=3.0)
    if kind == "combined":
        return make_estimator("combined", classical=("hold-last", "damped-velocity", "kalman-cv"),
                              k_max_s=8 / 30)
    return make_estimator(kind)


def _data():
    trials = short_trials(4, T=160)
    rng = np.random.default_rng(5)
    return ([random_stream(t, rng) for t in trials[:2]], [random_stream(trials[2], rng)],
            random_stream(trials[3], rng, condition="b1"))


def _fit(est, train, val):
    return est.fit(train, weight_streams=val) if est.name == "combined" else est.fit(train)


def _same(a, b) -> bool:
    """Parameter equality; a network compares by its weights (clone deep-copies what is not an estimator)."""
    if hasattr(a, "model") and hasattr(b, "model"):
        sa, sb = a.model.state_dict(), b.model.state_dict()
        return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    if hasattr(a, "get_params"):
        return type(a) is type(b) and all(_same(v, b.get_params(deep=False)[k])
                                          for k, v in a.get_params(deep=False).items())
    return a == b


def test_every_registry_name_is_covered() -> None:
    assert set(NAMES) <= {k.split("-neural")[0] for k in KINDS} | set(ESTIMATORS)


@pytest.mark.parametrize("kind", KINDS)
def test_clone_is_an_unfitted_copy_with_equal_parameters(kind: str) -> None:
    train, val, test = _data()
    est = _fit(_make(kind), train, val)
    copy = clone(est)  # raises if a constructor modified a parameter
    assert type(copy) is type(est) and copy is not est
    assert not any(k.endswith("_") and not k.startswith("_") for k in vars(copy))  # unfitted
    params, copied = est.get_params(deep=False), copy.get_params(deep=False)
    assert params.keys() == copied.keys() and all(_same(params[k], copied[k]) for k in params)
    np.testing.assert_array_equal(_fit(copy, train, val).estimate(test), est.estimate(test))


@pytest.mark.parametrize("kind", KINDS)
def test_fit_changes_no_parameter_and_adds_only_fitted_or_private_state(kind: str) -> None:
    train, val, _ = _data()
    est = _make(kind)
    before, names = est.get_params(deep=False), set(vars(est))
    _fit(est, train, val)
    after = est.get_params(deep=False)
    assert all(after[k] is before[k] for k in before)
    added = set(vars(est)) - names
    assert {a for a in added if not (a.endswith("_") or a.startswith("_"))} <= STREAM_STATE
    assert any(a.endswith("_") for a in added)


@pytest.mark.parametrize("kind", KINDS)
def test_pickled_fitted_estimator_estimates_the_same(kind: str) -> None:
    train, val, test = _data()
    est = _fit(_make(kind), train, val)
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(est)).estimate(test), est.estimate(test))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("check", [check_no_attributes_set_in_init, check_get_params_invariance,
                                   check_set_params, check_parameters_default_constructible],
                         ids=lambda c: c.__name__)
def test_sklearn_checks(kind: str, check) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # scikit-learn recommends validating parameters in ``fit``; here the constructor (and
        # ``set_params``) validate, deliberately: a bad live estimator fails where it is built, not at its
        # first tick. The check still asserts that a refused value leaves every parameter unchanged.
        warnings.filterwarnings("ignore", message=".*delay parameter validation until fit")
        check(kind, _make(kind))


def test_deep_params_and_nested_set_params() -> None:
    est = _make("combined-neural")
    deep = est.get_params(deep=True)
    assert deep["neural__beyond_horizon"] == "hold" and deep["neural"] is est.neural
    assert set(est.get_params(deep=False)) == set(deep) - {k for k in deep if "__" in k}
    est.set_params(neural__beyond_horizon="prior", k_max_s=10 / 30)
    assert est.neural.beyond_horizon == "prior" and est.k_max_s == 10 / 30
    with pytest.raises(ValueError, match="beyond_horizon"):
        est.set_params(neural__beyond_horizon="nope")
    assert est.neural.beyond_horizon == "prior"
    with pytest.raises(ValueError, match="unknown parameter"):
        est.set_params(nope__x=1)
