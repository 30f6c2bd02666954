"""User, task and trial from a file name, by a pattern such as ``{task}_{user}{rep}`` or ``{trial}_{arm}``.

Placeholders: ``{trial}`` (any text; default: the whole stem less the ``{arm}`` part), ``{user}`` (no
``_``, ``.`` or ``/``), ``{task}`` (any text), ``{rep}`` (digits), ``{arm}`` (no ``_``, ``.`` or ``/``),
``*`` (anything, ignored). A pattern with a ``/`` is matched against the path relative to the source
folder (without suffixes), else against the file's stem. JIGSAWS' ``Knot_Tying_B001`` (task, one capital
letter for the user, three digits) is recognised without a pattern.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from tipcast.kinematics.recordings.recording import RecordingError

JIGSAWS = re.compile(r"^(?P<task>[A-Za-z]+(?:_[A-Za-z]+)*)_(?P<user>[A-Z])(?P<rep>\d{3})$", re.ASCII)
_PARTS = {"trial": r".+?", "user": r"[^_./]+?", "task": r".+?", "rep": r"\d+", "arm": r"[^_./]+"}


@dataclass(frozen=True)
class Names:
    trial: str
    user: str
    task: str
    arm: str | None = None


def compile_pattern(pattern: str) -> re.Pattern[str]:
    out, pos = "", 0
    for m in re.finditer(r"\{(\w+)\}|\*", pattern):
        out += re.escape(pattern[pos:m.start()])
        if m.group(0) == "*":
            out += ".*?"
        elif m.group(1) in _PARTS:
            out += f"(?P<{m.group(1)}>{_PARTS[m.group(1)]})"
        else:
            raise RecordingError(f"pattern {pattern!r}: unknown placeholder {{{m.group(1)}}}; expected "
                                 f"{', '.join('{' + p + '}' for p in _PARTS)} or *")
        pos = m.end()
    out += re.escape(pattern[pos:])
    try:
        return re.compile(f"^{out}$")
    except re.error as e:  # a placeholder used twice
        raise RecordingError(f"pattern {pattern!r}: {e}") from None


def _key(path: Path, root: Path, pattern: str) -> str:
    if "/" in pattern:
        rel = path.relative_to(root) if path.is_relative_to(root) else path
        return str(rel.with_name(rel.name.split(".")[0]))
    return path.name.split(".")[0] if path.suffix.lower() != ".bag" else path.stem


def names_from_path(path: Path, root: Path, pattern: str | None, user: str | None, task: str | None
                    ) -> Names:
    """The trial, user and task of ``path`` (``user``/``task`` fill what the name does not say)."""
    stem = path.name.split(".")[0] if path.is_file() or path.suffix else path.name
    if pattern is None:
        m = JIGSAWS.match(stem)
        if m:
            return Names(trial=stem, user=m["user"], task=m["task"])
        return Names(trial=stem, user=user or "", task=task or "Recording")
    key = _key(path, root, pattern)
    m = compile_pattern(pattern).match(key)
    if not m:
        raise RecordingError(f"{path}: name {key!r} does not match the pattern {pattern!r}")
    parts = m.groupdict()
    arm = parts.get("arm")
    trial = parts.get("trial")
    if trial is None:
        trial = key if arm is None else (key[:m.start("arm")] + key[m.end("arm"):]).strip("_.-/")
    jig = JIGSAWS.match(trial)
    return Names(trial=trial, user=parts.get("user") or (jig["user"] if jig else user or ""),
                 task=parts.get("task") or (jig["task"] if jig else task or "Recording"), arm=arm)
