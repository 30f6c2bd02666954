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

from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from tipcast.keyfile import read_capped  # re-exported: moved there, a stdlib-only module the CLI loads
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


__all__ = ["FileSchema", "Finite", "Fraction", "NonNegative", "Positive", "checked", "read_capped"]
