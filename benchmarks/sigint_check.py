"""Does Ctrl-C stop a running `tipcast benchmark --workers 2`? Starts the quick profile (synthetic data) with
SIGINT at its default disposition, as a terminal would (a job started with `&` from a script ignores SIGINT,
and Python then installs no KeyboardInterrupt handler), sends SIGINT after N seconds (by then both workers are
training), and prints how long the process took to exit and whether any worker process was left.

    python benchmarks/sigint_check.py --after 45 --out /tmp/sigint-check
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--after", type=float, default=45.0, help="seconds before SIGINT")
    ap.add_argument("--out", type=Path, default=Path("/tmp/sigint-check"), help="benchmark folder (deleted)")
    a = ap.parse_args()
    shutil.rmtree(a.out, ignore_errors=True)
    cmd = [sys.executable, "-m", "tipcast", "benchmark", "--profile", "quick", "--workers", "2", "--out",
           str(a.out)]
    log = (a.out.parent / f"{a.out.name}.log").open("w")
    p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(a.after)
    t0 = time.perf_counter()
    os.kill(p.pid, signal.SIGINT)
    try:
        rc = p.wait(timeout=120)
        print(f"exit status {rc}, {time.perf_counter() - t0:.1f} s after SIGINT")
    except subprocess.TimeoutExpired:
        print("still running 120 s after SIGINT; sending SIGTERM to its process group")
        os.killpg(p.pid, signal.SIGTERM)
    t1 = time.perf_counter()
    while True:  # worker processes may take a moment to go after the main one
        left = subprocess.run(["pgrep", "-s", str(p.pid)], capture_output=True, text=True).stdout.split()
        if not left or time.perf_counter() - t1 > 10:
            break
        time.sleep(0.5)
    print(f"processes left in its session {time.perf_counter() - t1:.1f} s after the exit: {len(left)}")


if __name__ == "__main__":
    main()
