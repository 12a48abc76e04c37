"""benchmarks/halfcheetah.py --smoke: CEMTD3 against TD3 at an equal budget, across seeds, with its report."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_smoke_trains_both_at_an_equal_budget_and_reports(tmp_path):
    result = subprocess.run(
        [sys.executable, "benchmarks/halfcheetah.py", "--smoke", "--out", str(tmp_path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["algorithms"]) == {"td3", "cem_td3"}
    for algo, s in summary["algorithms"].items():
        assert s["runs"] == 2
        assert min(s["trained_timesteps"]) >= 200  # the equal budget (CEM-RL may finish its last generation)
        assert s["iqm"]["ci_low"] <= s["iqm"]["iqm"] <= s["iqm"]["ci_high"]
        run = json.loads((tmp_path / "runs" / algo / "seed_0" / "result.json").read_text())
        assert len(run["eval_returns"]) == 2 and run["curve"][-1]["timesteps"] == run["trained_timesteps"]
    tables = (tmp_path / "tables.md").read_text()
    assert "| TD3 | 2 |" in tables and "| CEM-TD3 | 2 |" in tables and "2 episodes per run" in tables
    assert (tmp_path / "learning_curves.png").stat().st_size > 1000
