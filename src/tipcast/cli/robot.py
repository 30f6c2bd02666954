"""``python -m tipcast.cli.robot patient|surgeon ...``: the two robot-side commands alone.

The same commands as ``tipcast patient`` / ``tipcast surgeon``, without importing every other command
(``tipcast.cli.main`` loads torch for training and export): a patient restarted after a crash is
commanding again seconds sooner (docs/ROBOT.md measures both).
"""

from __future__ import annotations

from tipcast.cli import patient, surgeon  # noqa: F401  (imported for their @app.command side effect)
from tipcast.cli.app import app

if __name__ == "__main__":
    app(prog_name="tipcast")
