"""Where the memory of importing one bag goes: each stage's peak of traced allocations (tracemalloc, what
numpy and Python allocate) and the process's peak resident size after it (``ru_maxrss``, which also holds
heap pages freed but kept by glibc), in this process, without the CLI's imports (torch).

Usage: ``PYTHONPATH=src python experiments/import_hour/profile.py /tmp/import_hour/hour_bag`` (the bag
``run.py`` writes).
"""

from __future__ import annotations

import resource
import sys
import tempfile
import tracemalloc
from pathlib import Path


def mark(stage: str) -> None:
    current, peak = tracemalloc.get_traced_memory()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(f"| {stage} | {current / 2**30:.2f} GiB | {peak / 2**30:.2f} GiB | {rss:.2f} GiB |", flush=True)
    tracemalloc.reset_peak()


def main() -> None:
    tracemalloc.start()
    from tipcast.kinematics.recordings.dataset import write_segment
    from tipcast.kinematics.recordings.importer import ImportOptions, grid_all, read_recordings

    print("| stage | traced after | traced peak | peak RSS so far |\n|---|---|---|---|")
    mark("start (imports)")
    opts = ImportOptions()
    recordings = list(read_recordings(Path(sys.argv[1]), opts))
    mark("read (bag -> tracks)")
    gridded, _ = grid_all(recordings, opts)
    mark("grid (tracks -> ticks)")
    with tempfile.TemporaryDirectory() as out:
        for segments, _report in gridded:
            for seg in segments:
                write_segment(Path(out), seg)
    mark("write (Parquet)")


if __name__ == "__main__":
    main()
