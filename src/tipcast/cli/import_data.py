"""``tipcast import`` and ``tipcast inspect``: a recording of any robot into a dataset every ``--data``
reads (the work is in ``tipcast.kinematics.recordings``; the mapping format: docs/RECORDINGS.md)."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Annotated

import typer

from tipcast.cli.app import app
from tipcast.cli.options import names as comma_list
from tipcast.cli.options import positive
from tipcast.kinematics.recordings import ImportOptions, Mapping, is_dataset, load_mapping, read_dataset
from tipcast.kinematics.recordings.dataset import read_manifest
from tipcast.kinematics.recordings.importer import import_dataset, prepare
from tipcast.kinematics.recordings.mapping import ONE_ARM, ArmColumns, parse_columns
from tipcast.kinematics.recordings.summary import (
    dataset_positions,
    plot_trial,
    segment_positions,
    summary_lines,
)
from tipcast.kinematics.recordings.trials import parse_trials_by

Opt = typer.Option


def _arm_specs(specs: list[str] | None, option: str) -> dict[str, list]:
    out = {}
    for spec in specs or []:
        arm, sep, cols = spec.partition("=")
        if not sep or not arm.strip() or not cols.strip():
            raise typer.BadParameter(f"expected ARM=COLS, e.g. PSM1=x1,y1,z1; got {spec!r}",
                                     param_hint=option)
        out[arm.strip()] = parse_columns(cols)
    return out


def build_mapping(mapping: Path | None, time: str | None, time_unit: str | None, unit: str | None,
                  arm: list[str] | None, velocity: list[str] | None, orientation: list[str] | None,
                  position: str | None, delimiter: str | None, header: bool | None, files: str | None,
                  names: str | None) -> Mapping:
    """The mapping file (if any) with the flags laid over it."""
    m = load_mapping(mapping) if mapping is not None else Mapping()
    if time is not None:
        m.time = parse_columns(time)[0] if time.strip() else None
    for attr, value in (("time_unit", time_unit), ("position_unit", unit), ("delimiter", delimiter),
                        ("header", header), ("files", files), ("names", names)):
        if value is not None:
            setattr(m, attr, {"tab": "\t", "comma": ","}.get(value, value) if attr == "delimiter" else value)
    for name, cols in _arm_specs(arm, "--arm").items():
        m.arms[name] = ArmColumns(position=cols)
    if position is not None:
        m.arms[ONE_ARM] = ArmColumns(position=parse_columns(position))
    for option, fname, specs in (("--velocity", "linear_velocity", velocity),
                                 ("--orientation", "orientation", orientation)):
        for name, cols in _arm_specs(specs, option).items():
            key = ONE_ARM if name == ONE_ARM or (m.files and name not in m.arms) else name
            if key not in m.arms:
                raise typer.BadParameter(f"arm {name!r} has no position (give --arm {name}=...)",
                                         param_hint=option)
            m.arms[key].optional[fname] = cols
    return m.check("the column mapping")


MAPPING_OPTS = {
    "mapping": Opt("--mapping", help="a TOML column mapping (docs/RECORDINGS.md); flags override it"),
    "time": Opt("--time", help="time column: a name or a 1-based index (default: t, time, timestamp ...)"),
    "time_unit": Opt("--time-unit", help="s, ms, us or ns (default s)"),
    "unit": Opt("--unit", help="position unit: m, mm or um (default m); velocities in unit/s"),
    "arm": Opt("--arm", help="ARM=X,Y,Z position columns of one arm (repeatable), e.g. PSM1=x1,y1,z1"),
    "velocity": Opt("--velocity", help="ARM=VX,VY,VZ velocity columns (repeatable; default: derived)"),
    "orientation": Opt("--orientation", help="ARM=QX,QY,QZ,QW quaternion columns (repeatable)"),
    "position": Opt("--position", help="X,Y,Z position columns of a one-arm file (with --files)"),
    "delimiter": Opt("--delimiter", help="',', tab, ';' or whitespace (default: from the first line)"),
    "header": Opt("--header/--no-header", help="whether the first line names the columns (default: auto)"),
    "files": Opt("--files", help="one file per arm, joined by this name pattern, e.g. '{trial}_{arm}'"),
    "names": Opt("--names", help="user/task/trial from file names, e.g. '{task}_{user}{rep}' "
                                 "(JIGSAWS' Knot_Tying_B001 is recognised without it)"),
    "task": Opt("--task", help="only this task (when names carry one), else the task's label"),
    "user": Opt("--user", help="user label where the names carry none"),
    "rate": Opt("--rate", help="tick rate in Hz (default: the median sample interval); resamples"),
    "pause": Opt("--pause", help="pause threshold in s (default max(0.1 s, 5 ticks))"),
    "trials_by": Opt("--trials-by", help="several trials per file or bag: gap:S (a gap of more than S s "
                                         "without samples ends a trial) or topic:NAME (a Bool/Joy topic, "
                                         "e.g. topic:/console/operator_present: each stretch it is true)"),
}


def _options(task: str | None, user: str | None, rate: float | None, pause: float | None, m: Mapping,
             trials_by: str | None = None) -> ImportOptions:
    parse_trials_by(trials_by)  # a bad spec: one line, before any file is read
    if rate is not None:
        positive(rate, "--rate")
    if pause is not None:
        positive(pause, "--pause")
    return ImportOptions(mapping=m, task=task, user=user, rate_hz=rate, pause_s=pause, trials_by=trials_by)


@app.command("import")
def import_command(
    src: Annotated[Path, typer.Argument(help="a file, a folder of files, a ROS bag or a JIGSAWS root")],
    out: Annotated[Path, typer.Option(help="the dataset folder to write (manifest.json + trials/)")],
    mapping: Annotated[Path | None, MAPPING_OPTS["mapping"]] = None,
    time: Annotated[str | None, MAPPING_OPTS["time"]] = None,
    time_unit: Annotated[str | None, MAPPING_OPTS["time_unit"]] = None,
    unit: Annotated[str | None, MAPPING_OPTS["unit"]] = None,
    arm: Annotated[list[str] | None, MAPPING_OPTS["arm"]] = None,
    velocity: Annotated[list[str] | None, MAPPING_OPTS["velocity"]] = None,
    orientation: Annotated[list[str] | None, MAPPING_OPTS["orientation"]] = None,
    position: Annotated[str | None, MAPPING_OPTS["position"]] = None,
    delimiter: Annotated[str | None, MAPPING_OPTS["delimiter"]] = None,
    header: Annotated[bool | None, MAPPING_OPTS["header"]] = None,
    files: Annotated[str | None, MAPPING_OPTS["files"]] = None,
    names: Annotated[str | None, MAPPING_OPTS["names"]] = None,
    task: Annotated[str | None, MAPPING_OPTS["task"]] = None,
    user: Annotated[str | None, MAPPING_OPTS["user"]] = None,
    rate: Annotated[float | None, MAPPING_OPTS["rate"]] = None,
    pause: Annotated[float | None, MAPPING_OPTS["pause"]] = None,
    trials_by: Annotated[str | None, MAPPING_OPTS["trials_by"]] = None,
    test_users: Annotated[str | None, Opt("--test-users", metavar="<users>", help="write this split into the "
                                          "manifest: test users, comma-separated (with --val-users)")] = None,
    val_users: Annotated[str | None, Opt("--val-users", metavar="<users>", help="... and validation users; "
                                         "every --data of it then splits so unless told otherwise")] = None,
) -> None:
    """Import a recording (CSV/TSV/text, Parquet, ROS bags, JIGSAWS) onto the tick grid as a dataset.

    Example: tipcast import run.csv --out data/mine
    """
    m = build_mapping(mapping, time, time_unit, unit, arm, velocity, orientation, position, delimiter, header,
                      files, names)
    opts = _options(task, user, rate, pause, m, trials_by)
    if test_users is not None or val_users is not None:
        opts.split = {"test": comma_list(test_users or ""), "val": comma_list(val_users or "")}
    if out.exists() and any(out.iterdir()) and not is_dataset(out):
        raise typer.BadParameter(f"{out} is not empty and not a tipcast dataset; give a new folder",
                                 param_hint="--out")
    if is_dataset(out):
        shutil.rmtree(out / "trials", ignore_errors=True)  # re-import: no stale trial from the last one
    manifest = import_dataset(src, out, opts)
    for line in summary_lines(manifest, *dataset_positions(out, manifest)):
        typer.echo(line)
    typer.echo(f"wrote {out / 'manifest.json'} and {len(manifest['trials'])} trial files; use --data {out}")


@app.command("inspect")
def inspect_command(
    src: Annotated[Path, typer.Argument(help="an imported dataset folder, or any source `import` reads")],
    plot: Annotated[Path | None, typer.Option(help="draw one trial's PSM positions into this .png")] = None,
    trial: Annotated[str | None, typer.Option(help="the trial to --plot (default: the first)")] = None,
    mapping: Annotated[Path | None, MAPPING_OPTS["mapping"]] = None,
    time: Annotated[str | None, MAPPING_OPTS["time"]] = None,
    time_unit: Annotated[str | None, MAPPING_OPTS["time_unit"]] = None,
    unit: Annotated[str | None, MAPPING_OPTS["unit"]] = None,
    arm: Annotated[list[str] | None, MAPPING_OPTS["arm"]] = None,
    velocity: Annotated[list[str] | None, MAPPING_OPTS["velocity"]] = None,
    position: Annotated[str | None, MAPPING_OPTS["position"]] = None,
    delimiter: Annotated[str | None, MAPPING_OPTS["delimiter"]] = None,
    header: Annotated[bool | None, MAPPING_OPTS["header"]] = None,
    files: Annotated[str | None, MAPPING_OPTS["files"]] = None,
    names: Annotated[str | None, MAPPING_OPTS["names"]] = None,
    task: Annotated[str | None, MAPPING_OPTS["task"]] = None,
    user: Annotated[str | None, MAPPING_OPTS["user"]] = None,
    rate: Annotated[float | None, MAPPING_OPTS["rate"]] = None,
    pause: Annotated[float | None, MAPPING_OPTS["pause"]] = None,
    trials_by: Annotated[str | None, MAPPING_OPTS["trials_by"]] = None,
) -> None:
    """Summarise a recording or a dataset: trials, users, duration, rate, jitter, pauses, ranges, problems.

    Example: tipcast inspect data/mine --plot trial.png
    """
    if is_dataset(src):
        manifest = read_manifest(src)
        positions = dataset_positions(src, manifest)
    else:
        m = build_mapping(mapping, time, time_unit, unit, arm, velocity, None, position, delimiter, header,
                          files, names)
        segments, manifest = prepare(src, _options(task, user, rate, pause, m, trials_by))
        positions = segment_positions(segments)
    for line in summary_lines(manifest, *positions):
        typer.echo(line)
    if plot is not None:
        trials = read_dataset(src, task) if is_dataset(src) else [s.to_trial() for s in segments]
        name = plot_trial(trials, manifest, trial, plot)
        typer.echo(f"wrote {plot} (trial {name})")
