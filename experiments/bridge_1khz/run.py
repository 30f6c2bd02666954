"""The 1 kHz benchmark: ``tipcast patient --rate 1000 --ros`` fed by ``tipcast surgeon`` (c3), 60 s.

Two processes as in front of a robot, the patient pinned to CPU 0 and the surgeon (and the DDS observer,
a plain-cyclonedds subscriber so that every publish is delivered to a reader) to CPU 1; on loopback, or
with ``--netns`` in two network namespaces joined by a veth pair. For each estimator kind:
  damped     damped velocity (classical; fitted and calibrated at start-up, JIGSAWS if present)
  combined   combined with a default-size Informer exported to ONNX (random weights: the cost of a trained
             one, not its accuracy; see common.py)
What it reports per kind (from the patient's --json): tick latency (due time -> both servo_cp written to
DDS) p50/p99/max, the critical path's own time, deadline misses (budget one tick = 1 ms) and their
fraction, skipped ticks, frames, the observer's samples and rate; and the machine's load average before
and after, since the numbers mean little on a shared machine.

    python experiments/bridge_1khz/run.py [--kinds damped,combined] [--seconds 60] [--netns]
                                          [--realtime 50] [--out experiments/bridge_1khz/results.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import secrets
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(REPO))
from common import JIGSAWS, default_informer_checkpoint, pipeline_model  # noqa: E402
from tests.runtime import netns  # noqa: E402
from tests.runtime.bridge_helpers import wait_bound  # noqa: E402
from tests.runtime.dds import OBSERVER, cyclone_xml  # noqa: E402

from tipcast.kinematics import load_or_synthesize, split_by_user  # noqa: E402


def _pin(cpu: int):  # noqa: ANN202
    def pre() -> None:
        if hasattr(os, "sched_setaffinity") and os.cpu_count() and os.cpu_count() > cpu:
            os.sched_setaffinity(0, {cpu})
    return pre


def run_kind(kind: str, seconds: float, work: Path, env: dict, hosts: netns.TwoHosts | None,
             realtime: int | None = None, spin_us: float = 0.0) -> dict:
    key = work / "key"
    key.write_bytes(secrets.token_bytes(32))
    key.chmod(0o600)
    data = JIGSAWS if (JIGSAWS / "Knot_Tying").is_dir() else None
    robot = [sys.executable, "-m", "tipcast.cli.robot"]
    patient_args = ["patient", "--key", str(key), "--rate", "1000", "--ros", "--seconds", str(seconds + 25),
                    "--json", str(work / f"{kind}.json"), "--watchdog-s", "1.0", "--spin-us", str(spin_us)]
    if realtime is not None:
        patient_args += ["--realtime", str(realtime)]
    if kind == "damped":
        model, _ = pipeline_model("damped", data)
        model.save(work / "damped")
        patient_args += ["--pipeline", str(work / "damped")]
    else:
        split = split_by_user(load_or_synthesize(data, "Knot_Tying"))
        ckpt = default_informer_checkpoint(split, Path(tempfile.mkdtemp(dir=work)))
        patient_args += ["--checkpoint", str(ckpt), "--backend", "onnx"]
        if data is not None:
            patient_args += ["--data", str(data)]
    addr = netns.PATIENT_ADDR if hosts else "127.0.0.1"
    port = 47400 + (kind == "combined")
    patient_args += ["--listen", f"{addr}:{port}"]

    def on(side: str, argv: list[str]) -> list[str]:
        return hosts.exec(side, argv) if hosts else argv

    observer = subprocess.Popen(on("patient", [sys.executable, "-I", str(OBSERVER), "--seconds",
                                               str(seconds + 600), "--idle", "5"]),
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                preexec_fn=_pin(1))
    patient = subprocess.Popen(on("patient", robot + patient_args), env=env, stdout=subprocess.DEVNULL,
                               stderr=open(work / f"{kind}.err", "w"), preexec_fn=_pin(0))  # noqa: SIM115
    try:
        if hosts is None:
            wait_bound(port, 600)
        else:  # the port is in the other namespace: wait for the patient's "listening" line
            deadline = time.monotonic() + 600
            while "listening" not in (work / f"{kind}.err").read_text() and time.monotonic() < deadline:
                time.sleep(0.2)
        surgeon_argv = robot + ["surgeon", "--to", f"{addr}:{port}", "--key", str(key), "--condition", "c3",
                                "--seconds", str(seconds), "--json", str(work / f"{kind}-surgeon.json")]
        if data is not None:
            surgeon_argv += ["--data", str(data)]
        load_before = os.getloadavg()
        surgeon = subprocess.run(on("surgeon", surgeon_argv), env=env, capture_output=True, text=True,
                                 preexec_fn=_pin(1), timeout=seconds + 600)
        time.sleep(1.0)  # the last delayed datagrams; then a clean stop with the summary (SIGINT)
        patient.send_signal(signal.SIGINT)
        patient.wait(timeout=120)
        load_after = os.getloadavg()
        out, _ = observer.communicate(timeout=60)  # it stops 5 s after the last sample
    finally:
        for p in (patient, observer):
            if p.poll() is None:
                p.terminate()
                p.wait(10)
    summary = json.loads((work / f"{kind}.json").read_text())
    seen = json.loads(out.strip().splitlines()[-1])
    return {"kind": kind, "estimator": summary["estimator"], "surgeon_rc": surgeon.returncode,
            "tick_latency_ms": summary["tick_latency_ms"], "tick_work_ms": summary["tick_work_ms"],
            "tick_publish_ms": summary.get("tick_publish_ms"),
            "sink_write_failures": summary.get("sink_write_failures"),
            "ticks": summary["ticks"], "deadline_misses": summary["deadline_misses"],
            "miss_fraction": summary["miss_fraction"], "skipped_ticks": summary["skipped_ticks"],
            "frames": summary["frames"], "frames_received": summary["frames_received"],
            "limit_violations": summary["limit_violations"], "observer": seen,
            **{k: summary.get(k) for k in ("ticks_while_preparing", "misses_while_preparing",
                                           "gc_collections")},
            "loadavg_before": load_before, "loadavg_after": load_after}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kinds", default="damped,combined")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--netns", action="store_true", help="two network namespaces over veth (root)")
    ap.add_argument("--realtime", type=int, default=None, help="the patient under SCHED_FIFO (priority)")
    ap.add_argument("--spin-us", type=float, default=0.0, help="the patient's --spin-us")
    ap.add_argument("--out", type=Path, default=HERE / "results.json")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="tipcast-1khz-"))
    env = {**os.environ, "PYTHONPATH": str(REPO / "src"), "OMP_NUM_THREADS": "1",
           "ROS_DOMAIN_ID": str(150 + os.getpid() % 50), "CYCLONEDDS_URI": cyclone_xml(work / "cyclone.xml")}
    if args.netns and (reason := netns.unavailable()):
        sys.exit(f"--netns: {reason}")
    results = []
    with (netns.TwoHosts() if args.netns else _Null()) as hosts:
        for kind in args.kinds.split(","):
            r = run_kind(kind, args.seconds, work, env, hosts if args.netns else None, args.realtime,
                         args.spin_us)
            results.append(r)
            lat = r["tick_latency_ms"]
            print(f"{kind:9s} ticks {r['ticks']:6d}  latency p50 {lat['p50_ms']:.3f} p99 {lat['p99_ms']:.3f} "
                  f"max {lat['max_ms']:.1f} ms  work max {r['tick_work_ms']['max_ms']:.1f} ms  "
                  f"publish max {(r['tick_publish_ms'] or {}).get('max_ms', 0):.1f} ms  "
                  f"misses {r['deadline_misses']} "
                  f"({100 * r['miss_fraction']:.2f} %)"
                  f"  observer {r['observer']['samples']} @ {r['observer']['rate_hz']:.0f} Hz  "
                  f"load {r['loadavg_before'][0]:.1f}->{r['loadavg_after'][0]:.1f}", flush=True)
    doc = {"command": " ".join([Path(sys.executable).name, *sys.argv]), "machine": {
        "cpus": os.cpu_count(), "platform": platform.platform(), "processor": platform.processor()},
        "seconds": args.seconds, "netns": args.netns, "realtime": args.realtime, "spin_us": args.spin_us,
        "results": results}
    args.out.write_text(json.dumps(doc, indent=2) + "\n")


class _Null:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        pass


if __name__ == "__main__":
    main()
