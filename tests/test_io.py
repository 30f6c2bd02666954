"""tipcast.io: atomic writes leave the old file or the new one, and a run lock refuses a second holder."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tipcast.io import LockHeldError, atomic_path, run_lock, write_json, write_text


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path) -> None:
    target = tmp_path / "a.json"
    write_json({"v": 1}, target)
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash mid-write")
    assert json.loads(target.read_text()) == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]  # no temporary left behind
    write_text("new\n", target)
    assert target.read_text() == "new\n"


def test_run_lock_refuses_a_second_holder_and_names_the_first(tmp_path) -> None:
    with run_lock(tmp_path), pytest.raises(LockHeldError, match=f"pid {os.getpid()}"), run_lock(tmp_path):
        pass
    with run_lock(tmp_path):  # released: can be taken again
        pass
    assert not (tmp_path / ".lock").exists()


def test_a_stale_lock_of_a_killed_process_is_taken_over(tmp_path) -> None:
    # a process that takes the lock and dies without releasing it (like kill -9)
    code = ("import os, sys; from tipcast.io import run_lock; "
            f"cm = run_lock({str(tmp_path)!r}); cm.__enter__(); os._exit(0)")
    subprocess.run([sys.executable, "-c", code], check=True)
    holder = json.loads((tmp_path / ".lock").read_text())
    assert holder["pid"] != os.getpid()
    with run_lock(tmp_path) as path:
        assert json.loads(path.read_text())["pid"] == os.getpid()
