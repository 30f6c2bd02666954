"""``tipcast benchmark``'s profile options reach the config the grid runs (no grid is run here)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from tipcast.cli import benchmark as cli_benchmark
from tipcast.cli.main import app


@pytest.mark.parametrize(("args", "louo", "n_ablations", "seeds"), [
    (["--profile", "full"], False, 10, 3),
    (["--profile", "full", "--no-ablations", "--seeds", "2"], False, 0, 2),
    (["--profile", "louo"], True, 0, 1),  # the louo profile implies the folds
])
def test_options_build_the_config(monkeypatch, tmp_path, args, louo, n_ablations, seeds):
    seen = {}

    def fake_run(cfg, out, **kw):
        seen["cfg"] = cfg
        return None, out / "report.md"

    monkeypatch.setattr(cli_benchmark, "run_benchmark", fake_run)
    r = CliRunner().invoke(app, ["benchmark", "--out", str(tmp_path / "b"), *args])
    assert r.exit_code == 0, r.output
    cfg = seen["cfg"]
    assert cfg.louo is louo and len(cfg.profile.ablations) == n_ablations and cfg.profile.seeds == seeds
