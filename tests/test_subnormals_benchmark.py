"""benchmarks/subnormals.py --smoke trains each variant with and without flushing and reports both."""

import json
import subprocess
import sys
from pathlib import Path

import torch as th

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

import subnormals  # noqa: E402


def test_subnormals_smoke_times_both_settings_and_checks_the_runs_agree(tmp_path):
    result = subprocess.run(
        [sys.executable, "benchmarks/subnormals.py", "--smoke", "--out", str(tmp_path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "subnormals.json").read_text())
    assert set(report["summary"]) == set(subnormals.VARIANTS)
    for variant, summary in report["summary"].items():
        assert summary["gradient_seconds_no_flush"] > 0 and summary["gradient_seconds_flush"] > 0, variant
        assert summary["speedup"] == summary["gradient_seconds_no_flush"] / summary["gradient_seconds_flush"]
        assert summary["gradient_phases"] >= 1, variant  # the smoke budget reaches the gradient steps
        assert summary["bitwise_equal"] is True, variant
        assert summary["max_subnormal_fraction_flush"] == 0.0, variant
    assert "bitwise equal" in (tmp_path / "subnormals.txt").read_text()


def test_subnormal_fraction_counts_only_subnormal_first_moments():
    weight = th.zeros(4, requires_grad=True)
    optimizer = th.optim.Adam([weight])
    weight.grad = th.ones(4)
    optimizer.step()
    tiny = th.finfo(th.float32).tiny
    optimizer.state[weight]["exp_avg"].copy_(th.tensor([tiny / 8, 0.0, tiny, -tiny / 2]))
    assert subnormals.subnormal_fraction(optimizer) == 0.5


def test_subnormals_rejects_bad_arguments_with_exit_status_2():
    result = subprocess.run(
        [sys.executable, "benchmarks/subnormals.py", "--repeats", "0"], cwd=REPO, capture_output=True, text=True
    )
    assert result.returncode == 2 and "--repeats=0" in result.stderr
