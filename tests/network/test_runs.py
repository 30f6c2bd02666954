"""network.stream.runs: the one finder of runs of True (outages when given ~received)."""

from __future__ import annotations

import numpy as np

from tipcast.network.metrics import run_lengths
from tipcast.network.stream import runs


def test_runs_by_hand():
    mask = np.array([1, 1, 0, 1, 0, 0, 0, 1], bool)
    starts, lengths = runs(mask)
    assert starts.tolist() == [0, 3, 7] and lengths.tolist() == [2, 1, 1]
    starts, lengths = runs(~mask)
    assert starts.tolist() == [2, 4] and lengths.tolist() == [1, 3]
    for empty in (np.zeros(0, bool), np.zeros(5, bool)):
        s, n = runs(empty)
        assert len(s) == len(n) == 0
    s, n = runs(np.ones(4, bool))
    assert s.tolist() == [0] and n.tolist() == [4]


def test_runs_cover_the_mask_and_agree_with_run_lengths():
    rng = np.random.default_rng(0)
    mask = rng.random(500) < 0.3
    starts, lengths = runs(mask)
    rebuilt = np.zeros_like(mask)
    for a, n in zip(starts, lengths, strict=True):
        assert not rebuilt[a : a + n].any()
        rebuilt[a : a + n] = True
    np.testing.assert_array_equal(rebuilt, mask)
    assert np.all(starts[1:] > starts[:-1] + lengths[:-1])  # maximal: runs never touch
    lost_runs, received_runs = run_lengths(mask)
    assert lost_runs.tolist() == lengths.tolist()
    assert received_runs.sum() == (~mask).sum()
