"""benchmarks/throughput.py --smoke measures all four algorithms side by side and writes its report."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_throughput_smoke_reports_rates_ratios_and_flops(tmp_path):
    result = subprocess.run(
        [sys.executable, "benchmarks/throughput.py", "--smoke", "--out", str(tmp_path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "throughput.json").read_text())
    algorithms = report["algorithms"]
    assert set(algorithms) == {"td3", "ddpg", "cem_td3", "cem_ddpg"}
    for name, summary in algorithms.items():
        assert summary["env_steps_per_s"] > 0 and summary["updates_per_s"] > 0, name
        assert 0 < summary["update_gflops"] and 0 < summary["fraction_of_matmul_peak"] < 1, name
    # SB3's TD3: one critic update per env step and an actor update every second one.
    assert algorithms["td3"]["updates_per_env_step"] == 1.5
    assert algorithms["ddpg"]["updates_per_env_step"] == 2.0
    # CEM-RL's reference budget with n_grad of pop_size 2 = 1: steps critic + steps actor updates per generation.
    assert algorithms["cem_td3"]["updates_per_env_step"] == 2.0
    ratio = algorithms["cem_td3"]["env_steps_per_s"] / algorithms["td3"]["env_steps_per_s"]
    assert report["ratios"]["cem_td3/td3"] == ratio
    flops = report["flops_per_update"]
    assert flops["2_critics"]["critic"] > flops["1_critics"]["critic"] > 0
    assert "cem_td3/td3 env steps/s" in (tmp_path / "throughput.txt").read_text()


def test_throughput_rejects_bad_arguments_with_exit_status_2():
    result = subprocess.run(
        [sys.executable, "benchmarks/throughput.py", "--rounds", "0"], cwd=REPO, capture_output=True, text=True
    )
    assert result.returncode == 2 and "--rounds=0" in result.stderr
