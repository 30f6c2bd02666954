"""Fuzz every reader of a file tipcast reads back (hypothesis): calibration, checkpoint, key. Whatever the
bytes, the reader returns something usable or raises one ``ValueError`` line (the CLI's exit code 2): no
other exception (a traceback), no hang (each example has a deadline; FIFOs and devices are refused before
a read), bounded memory (reads are capped; a huge file is refused by its size). The datagram parser and
the live receive loop have their own fuzzers (tests/runtime/test_fuzz.py).
"""

from __future__ import annotations

import json
import math
import os
import tracemalloc
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tipcast.estimators.neural import NeuralEstimator
from tipcast.network import CONDITIONS
from tipcast.neural.checkpoint import load_checkpoint
from tipcast.runtime.packet import load_key
from tipcast.safety import ConformalBound
from tipcast.safety.calibration import CALIBRATION_FORMAT, load_calibration

torch.set_num_threads(1)
FAST = settings(max_examples=40, deadline=5000, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
CHECKPOINT = Path(__file__).resolve().parent / "data" / "checkpoints" / "informer" / "best.pt"

values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.text(max_size=8)
    | st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, -1.0, 1e308, -0.0, 1e-320]),
    lambda inner: st.lists(inner, max_size=12) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12)


def _calibration_doc() -> dict:
    bound = ConformalBound(1.1, 8.0, quantiles=[0.01 * (b + 1) for b in range(11)],
                           sigma_default=[1e-3, 2e-3])
    return {"format": CALIBRATION_FORMAT, "task": "synthetic", "calibration_users": ["C"],
            "conditions": list(CONDITIONS), "seeds": [100], "bound": bound.to_dict()}


@st.composite
def mutated_doc(draw, doc: dict) -> dict:
    """``doc`` with 1-3 leaves replaced, deleted or given a sibling (at any depth)."""
    doc = json.loads(json.dumps(doc))
    for _ in range(draw(st.integers(1, 3))):
        node = doc
        while True:
            keys = list(node) if isinstance(node, dict) else list(range(len(node)))
            if not keys:
                break
            k = draw(st.sampled_from(keys))
            child = node[k]
            if isinstance(child, dict | list) and child and draw(st.booleans()):
                node = child
                continue
            action = draw(st.sampled_from(["replace", "delete", "add"]))
            if action == "replace":
                node[k] = draw(values)
            elif action == "delete":
                del node[k]
            elif isinstance(node, dict):
                node[draw(st.text(max_size=6))] = draw(values)
            else:
                node.append(draw(values))
            break
    return doc


def _one_line_value_error(exc: BaseException) -> None:
    assert isinstance(exc, ValueError), f"{type(exc).__name__}: {exc}"
    assert "\n" not in str(exc) and len(str(exc)) < 1000, str(exc)


@FAST
@given(doc=mutated_doc(_calibration_doc()))
def test_calibration_reader_fuzz(tmp_path, doc: dict) -> None:
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(doc, allow_nan=True))
    try:
        bound, _ = load_calibration(path)
    except Exception as exc:  # noqa: BLE001 - the property: only a one-line ValueError
        _one_line_value_error(exc)
        return
    q = bound.quantiles
    assert len(q) == 11 and all(math.isfinite(x) and x > 0 for x in q)
    assert all(math.isfinite(x) and x > 0 for x in bound.sigma_default)


@FAST
@given(data=st.binary(max_size=2000) | st.text(max_size=400).map(str.encode))
def test_calibration_reader_fuzz_bytes(tmp_path, data: bytes) -> None:
    path = tmp_path / "calibration.json"
    path.write_bytes(data)
    with pytest.raises(ValueError) as info:
        load_calibration(path)
    _one_line_value_error(info.value)


@st.composite
def mutated_checkpoint(draw) -> dict:
    ck = dict(torch.load(CHECKPOINT, weights_only=True))
    ck["stats"], ck["model_state"] = dict(ck["stats"]), dict(ck["model_state"])
    for _ in range(draw(st.integers(1, 2))):
        where = draw(st.sampled_from(["top", "stats", "params", "state", "prior"]))
        if where == "top":
            key = draw(st.sampled_from(sorted(ck)))
            if draw(st.booleans()):
                del ck[key]
            else:
                ck[key] = draw(values)
        elif where == "stats":
            ck["stats"][draw(st.sampled_from(sorted(ck["stats"])))] = draw(values)
        elif where == "params":
            name = draw(st.sampled_from(["d_model", "n_heads", "e_layers", "d_ff", "dropout", "linear_ticks",
                                         "max_len", "bogus"]))
            ck["model_params"] = {**ck["model_params"], name: draw(values | st.integers(0, 10**7))}
        elif where == "state":
            name = draw(st.sampled_from(sorted(ck["model_state"])))
            shape = draw(st.lists(st.integers(0, 6), max_size=3))
            ck["model_state"][name] = torch.full(shape, draw(st.floats(width=32, allow_nan=True)))
        else:
            ck["prior"] = {"gain": draw(values), "tau": draw(values)}
    return ck


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::hypothesis.errors.HypothesisWarning")  # a checkpoint's repr is 190 kB
@settings(FAST, max_examples=15, deadline=20000)  # a forged size takes seconds to build on the meta device
@given(ck=mutated_checkpoint())
def test_checkpoint_reader_fuzz(tmp_path, ck: dict) -> None:
    path = tmp_path / "best.pt"
    torch.save(ck, path)
    try:
        est = NeuralEstimator.from_checkpoint(path)
    except Exception as exc:  # noqa: BLE001 - the property: only a one-line ValueError
        _one_line_value_error(exc)
        return
    assert est.network_ is not None


@FAST
@given(data=st.binary(max_size=4000))
def test_checkpoint_reader_fuzz_bytes(tmp_path, data: bytes) -> None:
    path = tmp_path / "best.pt"
    path.write_bytes(data)
    with pytest.raises(ValueError) as info:  # CheckpointError
        load_checkpoint(path)
    _one_line_value_error(info.value)


@FAST
@given(data=st.binary(max_size=200), mode=st.integers(0o400, 0o777))
def test_key_reader_fuzz(tmp_path, data: bytes, mode: int) -> None:
    path = tmp_path / "key"
    path.unlink(missing_ok=True)
    path.write_bytes(data)
    path.chmod(mode)
    try:
        key = load_key(path)
    except Exception as exc:  # noqa: BLE001 - the property: only a one-line ValueError
        _one_line_value_error(exc)
        return
    assert 16 <= len(key) <= 64 and not mode & 0o077


def test_huge_files_and_devices_are_refused_in_bounded_memory(tmp_path) -> None:
    huge = tmp_path / "huge"
    with open(huge, "wb") as f:  # sparse: 4 GB of size, no disk
        f.truncate(4 << 30)
    huge.chmod(0o600)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo, 0o600)
    tracemalloc.start()
    try:
        for reader in (load_calibration, load_key, load_checkpoint):
            for path in (huge, fifo, Path("/dev/zero")):
                with pytest.raises((ValueError, FileNotFoundError)) as info:
                    reader(path)
                assert str(path) in str(info.value)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 8 << 20  # at most the calibration's 1 MB cap read, not gigabytes
