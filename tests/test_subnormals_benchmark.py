"""benchmarks/subnormals.py --smoke trains each variant with and without flushing and reports both."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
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
    optimizer.state[weight]["exp_avg_sq"].fill_(tiny / 8)  # second moments are not counted
    assert subnormals.subnormal_fraction([optimizer]) == 0.5
    other = th.optim.Adam([th.zeros(4, requires_grad=True)])
    other.param_groups[0]["params"][0].grad = th.ones(4)
    other.step()  # four normal first moments: pooled with the first optimizer's, 2 of 8 are subnormal
    assert subnormals.subnormal_fraction([optimizer, other]) == 0.25


@pytest.mark.parametrize(
    "argument, message",
    [(["--repeats", "0"], "--repeats=0"), (["--steps", "500", "--learning-starts", "500"], "--learning-starts=500")],
)
def test_subnormals_rejects_bad_arguments_with_exit_status_2(argument, message):
    result = subprocess.run([sys.executable, "benchmarks/subnormals.py", *argument], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 2 and message in result.stderr
