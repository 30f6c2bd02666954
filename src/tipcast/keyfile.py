"""Reading a shared key file, with the standard library only: the CLI checks ``--key`` before it loads numpy,
the estimators or torch, so a bad key answers in a fraction of a second (``tipcast.runtime.packet`` and
``tipcast.validation`` re-export these names)."""

from __future__ import annotations

import os
import stat
from pathlib import Path


def read_capped(path: Path | str, max_bytes: int, what: str) -> tuple[bytes, os.stat_result]:
    """At most ``max_bytes`` + 1 bytes of the regular file ``path`` (one more than allowed, so the caller
    sees a file that is too long), and its ``fstat``; anything but a regular file is a ``ValueError`` at once.

    Opened with ``O_NONBLOCK``: opening a FIFO for reading would otherwise wait for a writer forever.
    ``fstat`` of the open descriptor (not ``stat`` of the name) so the file checked is the file read."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise ValueError(f"cannot read {what} {path}: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a directory" if stat.S_ISDIR(st.st_mode)
                    else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
                    else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
            raise ValueError(f"{what} {path} is {kind}, not a regular file")
        chunks, left = [], max_bytes + 1
        while left > 0:
            chunk = os.read(fd, left)
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks), st
    except OSError as exc:
        raise ValueError(f"cannot read {what} {path}: {exc.strerror}") from None
    finally:
        os.close(fd)



#: A key file holds 16..64 raw bytes (HMAC-SHA256 hashes a longer key down to 32 first: more adds nothing),
#: plus at most one trailing newline; it is read with this cap, so /dev/zero or a huge file cannot fill memory
KEY_MIN_BYTES, KEY_MAX_BYTES = 16, 64


def load_key(path: Path | str) -> bytes:
    """Read a shared HMAC key file: 16..64 raw bytes (one trailing newline is stripped).

    Refused at once, with one line naming the file (a ``ValueError``): anything but a regular file (a FIFO
    would hang the read, ``/dev/zero`` fill the memory; ``read_capped`` above), a key of the
    wrong size, and a file that others than its owner may read or write, as ssh refuses an unprotected
    private key (the line gives the fix, ``chmod 600``)."""
    path = Path(path)
    data, st = read_capped(path, KEY_MAX_BYTES + 2, "key file")
    key = data[:-2] if data.endswith(b"\r\n") else data[:-1] if data.endswith(b"\n") else data
    if len(key) > KEY_MAX_BYTES:
        more = "more than " if len(data) > KEY_MAX_BYTES + 2 else ""
        raise ValueError(f"key file {path}: key is {more}{len(key)} bytes, at most {KEY_MAX_BYTES}")
    if len(key) < KEY_MIN_BYTES:
        raise ValueError(f"key file {path}: key is {len(key)} bytes, need at least {KEY_MIN_BYTES}")
    if st.st_mode & 0o077:
        raise ValueError(f"key file {path} is accessible by others (mode {st.st_mode & 0o777:04o}); "
                         f"run: chmod 600 {path}")
    return key


__all__ = ["KEY_MAX_BYTES", "KEY_MIN_BYTES", "load_key", "read_capped"]
