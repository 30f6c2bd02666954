"""The column mapping: which source columns are time, and each arm's position (and optional fields).

Given by a small TOML file (``--mapping``; ``tomllib``) or the same keys as CLI flags. A column is a name
(a string) or a 1-based index (an integer, counted as in the JIGSAWS readme)::

    time = "t"                # default: the first of t, time, time_s, timestamp, stamp
    time_unit = "ms"          # s, ms, us, ns (default s)
    position_unit = "mm"      # m, mm, um (default m); velocities are in position_unit per second
    delimiter = "whitespace"  # ",", "\\t", "whitespace" or "auto" (default: from the first line)
    header = false            # default: auto (a first line with a non-number is a header)
    files = "{trial}_{arm}.txt"        # one file per arm, joined into trials by this pattern
    names = "{task}_{user}{rep}"       # user / task / trial from the file name (JIGSAWS naming by default)

    [arms.PSM1]               # files holding several arms
    position = ["x1", "y1", "z1"]
    linear_velocity = ["vx1", "vy1", "vz1"]   # optional (else derived causally from position)
    orientation = ["qx1", "qy1", "qz1", "qw1"]  # optional quaternion x y z w
    gripper = "jaw1"                           # optional, rad

With ``files``, each file holds one arm: its columns go at the top level (``position = [2, 3, 4]``).
Without any arm columns, header names are read: ``<arm>_x/_y/_z`` (position), ``<arm>_vx/_vy/_vz``,
``<arm>_qx/_qy/_qz/_qw``, ``<arm>_gripper``, or tipcast's own ``psm_left.position.x`` names; in
one-arm files the bare ``x``, ``y``, ``z``, ``vx`` ... .
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from tipcast.kinematics.recordings.recording import LENGTH_UNITS, TIME_UNITS, RecordingError

Column = str | int
TIME_NAMES = ("t", "time", "time_s", "timestamp", "stamp", "seconds")
#: optional fields a mapping may name per arm, and their width
OPTIONAL = {"linear_velocity": 3, "orientation": 4, "rotation": 9, "angular_velocity": 3, "gripper": 1}
ONE_ARM = "*"  # the arm of a one-arm file (its name comes from the file pattern)
_AUTO = re.compile(r"^(?:(?P<arm>[A-Za-z][A-Za-z0-9]*)[_.])?(?P<kind>v|q|)(?P<axis>[xyzw])$")
_TIPCAST = re.compile(r"^(?P<arm>(?:psm|master)_(?:left|right))\.(?P<field>position|linear_velocity|"
                      r"angular_velocity|rotation|gripper)(?:\.(?P<axis>[xyz]|r\d\d))?$")
_KIND = {"": "position", "v": "linear_velocity", "q": "orientation"}


@dataclass
class ArmColumns:
    position: list[Column]
    optional: dict[str, list[Column]] = field(default_factory=dict)


@dataclass
class Mapping:
    time: Column | None = None
    time_unit: str = "s"
    position_unit: str = "m"
    delimiter: str = "auto"
    header: bool | None = None
    files: str | None = None
    names: str | None = None
    arms: dict[str, ArmColumns] = field(default_factory=dict)

    def check(self, where: str) -> Mapping:
        if self.time_unit not in TIME_UNITS:
            raise RecordingError(f"{where}: unknown time unit {self.time_unit!r}; expected s, ms, us, ns")
        if self.position_unit not in LENGTH_UNITS:
            raise RecordingError(f"{where}: unknown position unit {self.position_unit!r}; expected m, mm, um")
        if self.delimiter not in (",", "\t", ";", "whitespace", "auto"):
            raise RecordingError(f"{where}: unknown delimiter {self.delimiter!r}; expected ',', '\\t', ';', "
                                 "'whitespace' or 'auto'")
        for arm, cols in self.arms.items():
            if len(cols.position) != 3:
                raise RecordingError(f"{where}: arm {arm}: position needs 3 columns, got {cols.position}")
            for name, c in cols.optional.items():
                if name not in OPTIONAL or len(c) != OPTIONAL[name]:
                    raise RecordingError(f"{where}: arm {arm}: {name} needs {OPTIONAL.get(name, '?')} "
                                         f"columns, got {c}")
        return self

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _column(value: Any, where: str) -> Column:
    if isinstance(value, bool) or not isinstance(value, int | str):
        raise RecordingError(f"{where}: a column is a name or a 1-based index, got {value!r}")
    if isinstance(value, int) and value < 1:
        raise RecordingError(f"{where}: column indices count from 1, got {value}")
    return value


def parse_columns(text: str) -> list[Column]:
    """``"x,y,z"`` or ``"2,3,4"`` (digits are 1-based indices)."""
    return [int(c) if c.strip().isdigit() else c.strip() for c in text.split(",") if c.strip()]


def _arm(spec: dict[str, Any], where: str) -> ArmColumns:
    unknown = set(spec) - {"position", *OPTIONAL}
    if unknown:
        raise RecordingError(f"{where}: unknown keys {sorted(unknown)}; expected position, "
                             f"{', '.join(OPTIONAL)}")
    if "position" not in spec:
        raise RecordingError(f"{where}: missing 'position' (3 columns)")
    listed = {k: v if isinstance(v, list) else [v] for k, v in spec.items()}
    cols = {k: [_column(c, f"{where}.{k}") for c in v] for k, v in listed.items()}
    return ArmColumns(position=cols.pop("position"), optional=cols)


class _MappingFile(BaseModel):
    """The types of a mapping file's keys (the columns are checked by ``_arm``): strict, so that
    ``time_unit = ["ms"]`` or ``header = "no"`` is one line naming the key, not a TypeError later."""

    model_config = ConfigDict(strict=True, extra="forbid")
    time: str | int | None = None
    time_unit: str = "s"
    position_unit: str = "m"
    delimiter: str = "auto"
    header: bool | None = None
    files: str | None = None
    names: str | None = None
    arms: dict[str, dict[str, Any]] = {}
    position: Any = None
    linear_velocity: Any = None
    orientation: Any = None
    rotation: Any = None
    angular_velocity: Any = None
    gripper: Any = None


def _typed(doc: dict[str, Any], path: Path) -> None:
    known = sorted(_MappingFile.model_fields)
    unknown = set(doc) - set(known)
    if unknown:
        raise RecordingError(f"{path}: unknown keys {sorted(unknown)}; expected {', '.join(known)}")
    try:
        _MappingFile.model_validate(doc)
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(str(x) for x in err["loc"])
        raise RecordingError(f"{path}: not a usable mapping: {where}: {err['msg']}") from None


def load_mapping(path: Path) -> Mapping:
    """A ``Mapping`` from a TOML file; any bad key or value is a RecordingError naming the file."""
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RecordingError(f"{path}: mapping file not found") from None
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise RecordingError(f"{path}: not a valid TOML mapping: {e}") from None
    _typed(doc, path)
    arms = {name: _arm(spec, f"{path}: arms.{name}") for name, spec in doc.get("arms", {}).items()}
    top = {k: doc[k] for k in ("position", *OPTIONAL) if k in doc}
    if top:
        arms[ONE_ARM] = _arm(top, str(path))
    m = Mapping(time=_column(doc["time"], f"{path}: time") if "time" in doc else None,
                time_unit=doc.get("time_unit", "s"), position_unit=doc.get("position_unit", "m"),
                delimiter=doc.get("delimiter", "auto"), header=doc.get("header"), files=doc.get("files"),
                names=doc.get("names"), arms=arms)
    return m.check(str(path))


def auto_time(names: list[str], where: str) -> str:
    for n in names:
        if n.lower() in TIME_NAMES:
            return n
    raise RecordingError(f"{where}: no time column (none of {', '.join(TIME_NAMES)} in the header "
                         f"{names[:8]}{'...' if len(names) > 8 else ''}); give --time")


def auto_arms(names: list[str], where: str, one_arm: bool) -> dict[str, ArmColumns]:
    """Arm columns read from header names (see the module docstring)."""
    found: dict[str, dict[str, dict[str, str]]] = {}
    for n in names:
        m = _TIPCAST.match(n)
        if m:
            key = m["axis"] or "g"
            found.setdefault(m["arm"], {}).setdefault(m["field"], {})[key] = n
            continue
        m = _AUTO.match(n)
        if m and (m["arm"] is None) == one_arm and not (m["kind"] != "q" and m["axis"] == "w"):
            found.setdefault(m["arm"] or ONE_ARM, {}).setdefault(_KIND[m["kind"]], {})[m["axis"]] = n
        elif n.lower().endswith("gripper") and (n.lower() == "gripper") == one_arm:
            arm = ONE_ARM if one_arm else n[:-len("gripper")].rstrip("_.")
            found.setdefault(arm, {})["gripper"] = {"g": n}
    arms = {}
    for arm, fields in found.items():
        axes = {"position": "xyz", "linear_velocity": "xyz", "angular_velocity": "xyz", "orientation": "xyzw",
                "gripper": "g", "rotation": [f"r{i}{j}" for i in range(1, 4) for j in range(1, 4)]}
        cols = {f: [c[a] for a in axes[f]] for f, c in fields.items() if all(a in c for a in axes[f])}
        if "position" in cols:
            arms[arm] = ArmColumns(position=cols.pop("position"), optional=cols)
    if not arms:
        want = "x, y, z" if one_arm else "<arm>_x, <arm>_y, <arm>_z"
        raise RecordingError(f"{where}: no position columns found ({want} in the header "
                             f"{names[:8]}{'...' if len(names) > 8 else ''}); give --arm or a --mapping file")
    return arms
