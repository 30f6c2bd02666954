"""Key files: read from a regular file only, with a size cap, refused at once when others may read them."""

from __future__ import annotations

import os
import time

import pytest
from typer.testing import CliRunner

from tipcast.runtime.packet import KEY_MAX_BYTES, load_key, save_key

KEY = bytes(range(32))


def test_a_private_key_of_16_to_64_bytes_is_read(tmp_path) -> None:
    for n in (16, 32, 64):
        path = save_key(tmp_path / f"k{n}", KEY * 2 if n == 64 else KEY[:n])
        assert oct(path.stat().st_mode & 0o777) == oct(0o600)
        assert len(load_key(path)) == n
    (tmp_path / "nl").write_bytes(KEY + b"\r\n")
    (tmp_path / "nl").chmod(0o400)
    assert load_key(tmp_path / "nl") == KEY


def test_a_key_file_others_may_read_is_refused_with_the_fix(tmp_path) -> None:
    path = tmp_path / "k"
    path.write_bytes(KEY)
    for mode in (0o644, 0o640, 0o604, 0o660):
        path.chmod(mode)
        with pytest.raises(ValueError, match=f"mode {mode:04o}.*chmod 600 {path}"):
            load_key(path)


def test_a_key_too_long_or_too_short_is_refused(tmp_path) -> None:
    for n, what in ((KEY_MAX_BYTES + 1, "at most 64"), (10_000, "more than"), (15, "at least 16")):
        path = tmp_path / f"k{n}"
        path.write_bytes(b"x" * n)
        path.chmod(0o600)
        with pytest.raises(ValueError, match=what):
            load_key(path)


def test_fifo_dev_zero_and_a_folder_are_refused_at_once(tmp_path) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo, 0o600)
    for path, kind in ((fifo, "a FIFO"), ("/dev/zero", "a device"), (tmp_path, "a directory")):
        start = time.monotonic()
        with pytest.raises(ValueError, match=kind):
            load_key(path)
        assert time.monotonic() - start < 1.0


@pytest.mark.parametrize("special", ["fifo", "/dev/zero"])
def test_demo_key_fifo_or_dev_zero_exits_2_at_once(tmp_path, special: str) -> None:
    from tipcast.cli.main import app

    path = special
    if special == "fifo":
        path = str(tmp_path / "fifo")
        os.mkfifo(path, 0o600)
    start = time.monotonic()
    r = CliRunner().invoke(app, ["demo", "--key", path, "--seconds", "1"])
    assert r.exit_code == 2, r.output
    assert "not a regular file" in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1
    assert time.monotonic() - start < 5.0
