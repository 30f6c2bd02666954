"""How long and how much memory does ``tipcast import`` take for one hour of 1 kHz two-arm data?

Writes the hour (3.6 M samples per arm, PSM1 and PSM2, jittered clock, 6-decimal metres as loggers write)
as one CSV and as one ROS 2 mcap bag (PoseStamped per arm, CDR bytes built with numpy and written with
rosbags' Writer), then times ``tipcast import SRC --out DIR`` in a child process and reads its peak
resident memory (``resource.getrusage(RUSAGE_CHILDREN)``). Target (issue 29): <= 30 s and <= 2 GB each.

Usage: ``PYTHONPATH=src python experiments/import_hour/run.py [--seconds 3600] [--work /tmp/import_hour]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv

RATE = 1000.0


def make(seconds: float, seed: int = 0) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    n = int(seconds * RATE)
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE + rng.normal(0, 0.05 / RATE, n)
    arms = {}
    for k, arm in enumerate(("PSM1", "PSM2")):
        w = np.array([0.31, 0.53, 0.71]) * (1 + 0.1 * k)
        arms[arm] = 0.05 + 0.02 * np.sin(np.outer(t, w) + k)
    return t, arms


def write_csv(path: Path, t: np.ndarray, arms: dict[str, np.ndarray]) -> None:
    cols = {"t": np.round(t, 6)}
    for arm, pos in arms.items():
        for j, c in enumerate("xyz"):
            cols[f"{arm}_{c}"] = np.round(pos[:, j], 6)
    pcsv.write_csv(pa.table(cols), path)


def _pose_cdr(t: np.ndarray, pos: np.ndarray, frame_id: bytes) -> np.ndarray:
    """(n, size) uint8: little-endian CDR PoseStamped messages (layout of geometry_msgs/msg/PoseStamped)."""
    n = len(t)
    ns = np.round(t * 1e9).astype(np.int64)
    head = 4 + 8 + 4 + len(frame_id) + 1
    pad = (-(head - 4)) % 8
    size = head + pad + 7 * 8
    buf = np.zeros((n, size), np.uint8)
    buf[:, :4] = np.frombuffer(b"\x00\x01\x00\x00", np.uint8)
    buf[:, 4:8] = (ns // 10**9).astype("<i4").view(np.uint8).reshape(n, 4)
    buf[:, 8:12] = (ns % 10**9).astype("<u4").view(np.uint8).reshape(n, 4)
    buf[:, 12:16] = np.frombuffer(np.uint32(len(frame_id) + 1).tobytes(), np.uint8)
    buf[:, 16:16 + len(frame_id)] = np.frombuffer(frame_id, np.uint8)
    vals = np.zeros((n, 7))
    vals[:, :3], vals[:, 6] = pos, 1.0  # identity orientation (x y z w)
    buf[:, head + pad:] = vals.astype("<f8").view(np.uint8).reshape(n, 56)
    return buf


def write_mcap(path: Path, t: np.ndarray, arms: dict[str, np.ndarray]) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    msgtype = "geometry_msgs/msg/PoseStamped"
    ns = np.round(t * 1e9).astype(np.int64)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {arm: w.add_connection(f"/{arm}/measured_cp", msgtype, typestore=ts) for arm in arms}
        bufs = {arm: _pose_cdr(t, pos, f"{arm}_base".encode()) for arm, pos in arms.items()}
        # check the hand-built bytes against rosbags' own decoder once
        msg = ts.deserialize_cdr(bufs["PSM1"][0].tobytes(), msgtype)
        assert abs(msg.pose.position.x - arms["PSM1"][0, 0]) < 1e-15
        for i, stamp in enumerate(ns.tolist()):
            for arm, conn in conns.items():
                w.write(conn, stamp, bufs[arm][i].tobytes())


def timed_import(src: Path, out: Path) -> tuple[float, float, float]:
    """(wall s, CPU s (user + system), peak resident GiB) of one ``tipcast import`` child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "tipcast", "import", str(src), "--out", str(out)], check=True,
                   stdout=subprocess.DEVNULL, env={**os.environ, "OMP_NUM_THREADS": "1"})
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, after.ru_maxrss / 2**20  # ru_maxrss: kB on Linux, the largest child so far


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3600.0)
    ap.add_argument("--work", type=Path, default=Path("/tmp/import_hour"))
    ap.add_argument("--formats", default="csv,mcap")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    t, arms = make(args.seconds)
    for fmt in args.formats.split(","):
        src = args.work / ("hour.csv" if fmt == "csv" else "hour_bag")
        if not src.exists():
            t0 = time.perf_counter()
            (write_csv if fmt == "csv" else write_mcap)(src, t, arms)
            print(f"wrote {src} in {time.perf_counter() - t0:.0f} s")
        size = sum(p.stat().st_size for p in ([src] if src.is_file() else src.rglob("*")))
        wall, cpu, gib = timed_import(src, args.work / f"ds_{fmt}")
        load = os.getloadavg()[0]
        print(f"| {fmt} | {args.seconds:g} s x {RATE:g} Hz x 2 arms | {size / 2**20:.0f} MiB | "
              f"wall {wall:.1f} s | CPU {cpu:.1f} s | {gib:.2f} GiB | load {load:.1f} on {os.cpu_count()} "
              "cores |")


if __name__ == "__main__":
    main()
