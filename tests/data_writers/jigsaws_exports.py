"""JIGSAWS trials written out as another lab would export them: CSV, Parquet and ROS 2 mcap bags.

Independent of tipcast on purpose (numpy, scipy, pyarrow and rosbags only; the JIGSAWS text files are read
here with np.loadtxt): the key acceptance check imports these with ``tipcast import`` and expects the very
numbers of tipcast's native JIGSAWS loader, so the writer must not share tipcast's code.

- CSV, one file per trial, a header: ``t`` (s), ``<ARM>_x/_y/_z`` (m), ``<ARM>_vx/_vy/_vz`` (m/s) for
  PSM1, PSM2, MTML, MTMR.
- Parquet, one file per trial, other units: ``time_ms`` (ms), positions in mm, velocities in mm/s.
- ROS 2 bags (mcap), one bag per trial: ``/PSM1/measured_cp`` and ``/PSM2/measured_cp``
  (geometry_msgs/PoseStamped) with ``/PSM1/measured_cv``, ``/PSM2/measured_cv`` (TwistStamped: the
  velocity damped velocity needs), header stamps at round(i * 1e9 / 30) ns.

Usage: ``python tests/data_writers/jigsaws_exports.py ../shared/data/jigsaws OUT [--task Knot_Tying]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
from scipy.spatial.transform import Rotation

RATE = 30.0
# JIGSAWS readme: 4 blocks of 19 columns (left MTM, right MTM, left PSM, right PSM); in a block: position 3,
# rotation 9, linear velocity 3, angular velocity 3, gripper 1
BLOCKS = {"MTML": 0, "MTMR": 19, "PSM2": 38, "PSM1": 57}  # dVRK's names: MTMR drives PSM1 (the right)


def trials(root: Path, task: str) -> list[tuple[str, np.ndarray]]:
    folder = root / task / "kinematics" / "AllGestures"
    return [(p.stem, np.loadtxt(p, ndmin=2)) for p in sorted(folder.glob(f"{task}_*.txt"))]


def _columns(frames: np.ndarray, scale: float) -> dict[str, np.ndarray]:
    cols = {}
    for arm, b in BLOCKS.items():
        for j, c in enumerate("xyz"):
            cols[f"{arm}_{c}"] = frames[:, b + j] * scale
        for j, c in enumerate("xyz"):
            cols[f"{arm}_v{c}"] = frames[:, b + 12 + j] * scale
    return cols


def write_csv(name: str, frames: np.ndarray, out: Path) -> None:
    cols = {"t": np.arange(len(frames)) / RATE, **_columns(frames, 1.0)}
    out.mkdir(parents=True, exist_ok=True)
    pcsv.write_csv(pa.table(cols), out / f"{name}.csv")  # pyarrow writes the shortest exact repr


def write_parquet(name: str, frames: np.ndarray, out: Path) -> None:
    cols = {"time_ms": np.arange(len(frames)) * (1000.0 / RATE), **_columns(frames, 1000.0)}
    out.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(cols), out / f"{name}.parquet")


def write_bag(name: str, frames: np.ndarray, out: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    M = ts.types
    Header, Time = M["std_msgs/msg/Header"], M["builtin_interfaces/msg/Time"]
    Pose, PoseStamped = M["geometry_msgs/msg/Pose"], M["geometry_msgs/msg/PoseStamped"]
    Point, Quaternion = M["geometry_msgs/msg/Point"], M["geometry_msgs/msg/Quaternion"]
    Twist, TwistStamped, Vector3 = (M["geometry_msgs/msg/Twist"], M["geometry_msgs/msg/TwistStamped"],
                                    M["geometry_msgs/msg/Vector3"])
    out.mkdir(parents=True, exist_ok=True)
    stamps = np.round(np.arange(len(frames)) * (1e9 / RATE)).astype(np.int64)
    with Writer(out / name, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for arm in ("PSM1", "PSM2"):
            b = BLOCKS[arm]
            cp = w.add_connection(f"/{arm}/measured_cp", PoseStamped.__msgtype__, typestore=ts)
            cv = w.add_connection(f"/{arm}/measured_cv", TwistStamped.__msgtype__, typestore=ts)
            quat = Rotation.from_matrix(frames[:, b + 3:b + 12].reshape(-1, 3, 3)).as_quat()
            for i, ns in enumerate(stamps.tolist()):
                head = Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=f"{arm}_base")
                p, v, q = frames[i, b:b + 3], frames[i, b + 12:b + 18], quat[i]
                orient = Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])
                point = Point(x=p[0], y=p[1], z=p[2])
                pose = PoseStamped(header=head, pose=Pose(position=point, orientation=orient))
                twist = TwistStamped(header=head, twist=Twist(linear=Vector3(x=v[0], y=v[1], z=v[2]),
                                                              angular=Vector3(x=v[3], y=v[4], z=v[5])))
                w.write(cp, ns, ts.serialize_cdr(pose, PoseStamped.__msgtype__))
                w.write(cv, ns, ts.serialize_cdr(twist, TwistStamped.__msgtype__))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--task", default="Knot_Tying")
    ap.add_argument("--formats", default="csv,parquet,mcap")
    args = ap.parse_args(argv)
    formats = args.formats.split(",")
    for name, frames in trials(args.root, args.task):
        if "csv" in formats:
            write_csv(name, frames, args.out / "csv")
        if "parquet" in formats:
            write_parquet(name, frames, args.out / "parquet")
        if "mcap" in formats:
            write_bag(name, frames, args.out / "mcap")


if __name__ == "__main__":
    main()
