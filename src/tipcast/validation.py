"""What every file tipcast reads back goes through before it is used: a schema, and a capped read.

The schemas themselves sit beside their readers (``tipcast.safety.calibration.CalibrationFile``,
``tipcast.neural.checkpoint.CheckpointFile``; the key file in ``tipcast.runtime.packet.load_key``); this
module holds what they share:

- pydantic validates (a well-kept library, already the configs' validator: ``tipcast.models.params``), so
  no reader hand-writes its own type, range and length checks. ``Finite``, ``Positive``, ``NonNegative``
  and ``Fraction`` are the number types the schemas are written in (NaN and ±inf refused everywhere);
  :func:`checked` turns pydantic's report into one ``ValueError`` line naming the file and each bad field
  (``describe``, the configs' formatter), which the CLI shows as ``error: …`` with exit code 2.
- :func:`read_capped`: a file is read only if it is a regular file, and at most ``max_bytes`` of it — a
  FIFO would block ``open`` and ``read`` forever, ``/dev/zero`` would fill the memory, so both are refused
  from ``fstat`` before a byte is read (opened non-blocking, so even the open returns at once).

Standard library and pydantic only, so every layer may import it.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from tipcast.models.params import describe

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Fraction = Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)]

S = TypeVar("S", bound=BaseModel)
#: bad fields named in the one line (a file with every number NaN has hundreds)
MAX_FIELDS = 3


class FileSchema(BaseModel):
    """Base of the schemas of files read back: strict types (a string is not a number, 1 is not True);
    keys the schema does not name are kept and passed on (a newer writer may add fields a reader ignores)."""

    model_config = ConfigDict(strict=True, extra="allow", arbitrary_types_allowed=True)


def checked(schema: type[S], data: Any, source: str, what: str) -> S:
    """``schema`` validated from ``data``, or a ``ValueError``: ``SOURCE: not a usable WHAT: field: why``."""
    if not isinstance(data, dict):
        raise ValueError(f"{source}: not a usable {what}: expected a table of fields, got "
                         f"{type(data).__name__}")
    try:
        return schema.model_validate(data)
    except ValidationError as exc:
        parts = describe(exc).split("; ")  # one line, and a short one: the first few fields
        more = f"; and {len(parts) - MAX_FIELDS} more" if len(parts) > MAX_FIELDS else ""
        raise ValueError(f"{source}: not a usable {what}: {'; '.join(parts[:MAX_FIELDS])}{more}") from None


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


__all__ = ["FileSchema", "Finite", "Fraction", "NonNegative", "Positive", "checked", "read_capped"]
