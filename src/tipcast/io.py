"""Atomic, private file writes: the one way tipcast writes a result, a checkpoint, a calibration, a key, a
figure or a trace.

Everything is written to a temporary file in the target's own folder, flushed to the disk (``fsync``) and
moved over the target with ``os.replace`` (atomic on POSIX within one file system; the folder is synced
too, so the rename survives a power cut), so a reader — or a run resumed after kill -9 — sees the old
file or the new one, never half of one; a failure removes the temporary.

Private: every file is written mode 0600 (``mkstemp`` creates the temporary so, and ``os.replace`` keeps
it: no other user can read a key, a checkpoint or a calibration, whatever the umask), and every folder
this module creates is 0700 (``private_dir``; an existing folder is left as it is). Standard library and
numpy only (matplotlib figures are passed in, torch objects go through ``atomic_path``), so any layer may
import it.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np


@contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; moved onto ``path`` when the block exits cleanly.

    The temporary keeps ``path``'s suffix (some writers, e.g. matplotlib, pick the format from it).
    """
    path = Path(path)
    private_dir(path.parent)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, PRIVATE_FILE)  # a writer that replaced the temporary (e.g. by its own rename) too
        _fsync(tmp)
        os.replace(tmp, path)
        _fsync(path.parent)
    finally:
        tmp.unlink(missing_ok=True)


#: the modes of what tipcast writes: files only their owner reads, folders only their owner enters
PRIVATE_FILE, PRIVATE_DIR = 0o600, 0o700


def private_dir(folder: Path | str) -> Path:
    """``folder`` and its missing parents, created 0700 (an existing folder keeps its mode)."""
    folder = Path(folder)
    if not folder.is_dir():
        missing = [p for p in (folder, *folder.parents) if not p.exists()]
        for p in reversed(missing):
            with contextlib.suppress(FileExistsError):  # another process made it in between
                p.mkdir(mode=PRIVATE_DIR)
        folder.mkdir(parents=True, exist_ok=True)  # raises as mkdir does when the path is a file
    return folder


def _fsync(path: Path) -> None:
    """Flush a file's (or a folder's: the entry of a rename) data to the disk; a file system that cannot
    sync a folder (some network ones) is not an error."""
    flags = os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes(data: bytes, path: Path | str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(text: str, path: Path | str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_json(obj: Any, path: Path | str) -> Path:
    """JSON with a 2-space indent and a final newline (NaN allowed, as Python's json writes it)."""
    return write_text(json.dumps(obj, indent=2, allow_nan=True) + "\n", path)


def save_npz(path: Path | str, **arrays: Any) -> Path:
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)
    return Path(path)


def save_figure(fig: Any, path: Path | str, **savefig_kw: Any) -> Path:
    """``fig.savefig`` atomically, then close the figure (also when saving fails)."""
    import matplotlib.pyplot as plt  # only callers that already draw pay for matplotlib

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, **savefig_kw)
    finally:
        plt.close(fig)
    return Path(path)


class LockHeldError(RuntimeError):
    """Another live process holds the lock on a run folder."""


@contextmanager
def run_lock(folder: Path | str) -> Iterator[Path]:
    """Hold ``folder/.lock`` for the duration of a run: a second process on the same folder is refused.

    The lock file records the holder's pid, host and command line. A lock left by a process that no longer
    exists on this host (killed with -9) is stale: it is taken over, with no error. ``O_EXCL`` creation makes
    taking the lock atomic, so two processes starting together cannot both get it.
    """
    folder = private_dir(folder)
    path = folder / ".lock"
    me = {"pid": os.getpid(), "host": socket.gethostname(), "command": " ".join(sys.argv),
          "started": time.strftime("%Y-%m-%d %H:%M:%S")}
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)  # who holds it: no secret
        except FileExistsError:
            holder = _read_lock(path)
            if holder is not None and not _stale(holder):
                raise LockHeldError(
                    f"{folder} is in use by pid {holder.get('pid')} on {holder.get('host')} (since "
                    f"{holder.get('started')}: {holder.get('command')!r}); wait for it to finish or use "
                    f"another --out (if that process is gone, delete {path})") from None
            path.unlink(missing_ok=True)  # stale (or unreadable half-written) lock of a dead process
            continue
        with os.fdopen(fd, "w") as f:
            json.dump(me, f)
        break
    else:
        raise LockHeldError(f"{path}: could not take the lock (another process keeps taking it)")
    try:
        yield path
    finally:
        if (_read_lock(path) or {}).get("pid") == me["pid"]:
            path.unlink(missing_ok=True)


def _read_lock(path: Path) -> dict | None:
    """The holder's record; a lock file created an instant ago may not be written yet, so an unreadable
    young file is read once more before it counts as garbage."""
    for attempt in range(2):
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            try:
                young = time.time() - path.stat().st_mtime < 2.0
            except OSError:
                return None
            if attempt or not young:
                return None
            time.sleep(0.5)
    return None


def _stale(holder: dict) -> bool:
    """The holder ran on this host and its pid is gone. A lock from another host is never judged stale."""
    if holder.get("host") != socket.gethostname():
        return False
    try:
        os.kill(int(holder["pid"]), 0)
    except ProcessLookupError:
        return True
    except (PermissionError, KeyError, ValueError, TypeError):
        return False
    return False
