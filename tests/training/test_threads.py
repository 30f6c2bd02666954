"""Training's torch threads come from the cores this process may use (issue 28, item 8)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from tipcast.training import threads
from tipcast.training.config import TrainConfig


@pytest.fixture
def cores(monkeypatch):
    """Pretend the process may run on ``n`` cores (its CPU affinity); torch's count is restored after."""
    before = torch.get_num_threads()

    def set_cores(n: int) -> None:
        monkeypatch.setattr(threads.os, "sched_getaffinity", lambda pid: set(range(n)))

    yield set_cores
    torch.set_num_threads(before)


@pytest.mark.parametrize(("n", "default"), [(1, 1), (2, 1), (16, 15)])
def test_the_default_leaves_one_usable_core_to_the_rest_of_the_machine(cores, n: int, default: int) -> None:
    cores(n)
    assert threads.usable_cores() == n
    assert threads.configure_threads(None) == default == torch.get_num_threads()


def test_a_requested_count_is_kept_up_to_the_usable_cores(cores) -> None:
    cores(4)
    assert threads.configure_threads(3) == 3 == torch.get_num_threads()
    assert threads.configure_threads(64) == 4 == torch.get_num_threads()  # never more threads than cores


def test_the_config_default_is_none_and_a_count_below_one_is_refused() -> None:
    assert TrainConfig().num_threads is None
    assert TrainConfig(num_threads=2).num_threads == 2
    with pytest.raises(ValueError, match="num_threads"):
        TrainConfig.from_dict({"num_threads": 0})


def test_a_fresh_process_gets_one_inter_op_thread_and_its_affinity_counts() -> None:
    # a fresh interpreter: torch allows the inter-op count once, before any parallel work; the affinity is
    # narrowed to one core first, as taskset or a batch scheduler would
    code = ("import json, os; os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]}); import torch; "
            "from tipcast.training.threads import configure_threads; n = configure_threads(8); "
            "print(json.dumps([n, torch.get_num_threads(), torch.get_num_interop_threads()]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         timeout=120)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [1, 1, 1]
