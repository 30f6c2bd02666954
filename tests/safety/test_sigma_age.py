"""sigma_age: the staleness of the bound's difficulty score, where the reference really updates σ."""

from __future__ import annotations

import numpy as np

from tipcast.safety.shadow import ShadowReference, sigma_age

from .helpers import bursty, walk_trial


def test_sigma_age_is_zero_exactly_where_the_reference_updates_sigma_and_counts_up_between() -> None:
    rng = np.random.default_rng(7)
    trial = walk_trial(rng, T=500)
    rec = bursty(rng, 500)
    _, ok, sigma1 = ShadowReference(1.0, 8.0, horizon=10).offline(trial.frames, rec)
    age = sigma_age(rec)
    updated = ok[:, 0]  # the 1-step shadow scored: σ's EWMA takes a new error
    np.testing.assert_array_equal(age == 0, updated)
    first = int(np.flatnonzero(updated)[0])
    assert (age[:first] == 10**9).all() and np.isnan(sigma1[:first]).all()
    np.testing.assert_array_equal(np.diff(age[first:])[~updated[first + 1:]], 1)
    # σ does not change while its age counts up
    stale = np.flatnonzero(age[first:] > 0) + first
    np.testing.assert_array_equal(sigma1[stale], sigma1[stale - 1])
