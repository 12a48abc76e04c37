"""The environment's command-line demo and benchmark run, print what they measured and write their results."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=300)


def test_demo_rollout_prints_both_terrains_and_both_policies():
    result = run("-m", "quadruped_env", "--steps", "30")
    assert result.returncode == 0, result.stderr
    rows = [line.split() for line in result.stdout.splitlines()[2:]]
    assert [(row[0], row[1]) for row in rows] == [
        ("QuadrupedFlat-v0", "stand"),
        ("QuadrupedFlat-v0", "trot"),
        ("QuadrupedRough-v0", "stand"),
        ("QuadrupedRough-v0", "trot"),
    ]
    assert all(int(row[3]) == 30 for row in rows)


def test_demo_rejects_bad_steps_with_exit_status_2():
    result = run("-m", "quadruped_env", "--steps", "0")
    assert result.returncode == 2
    assert "--steps=0" in result.stderr and "Traceback" not in result.stderr


def test_env_throughput_smoke_writes_its_results(tmp_path):
    result = run("benchmarks/env_throughput.py", "--smoke", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "env_throughput.json").read_text())
    rates = report["median_per_second"]
    assert set(rates) == {"QuadrupedFlat-v0", "QuadrupedRough-v0", "Ant-v5", "mj_step QuadrupedFlat", "mj_step QuadrupedRough"}
    assert all(rate > 0 for rate in rates.values())
    assert report["flat_over_ant"] == rates["QuadrupedFlat-v0"] / rates["Ant-v5"]
    assert "QuadrupedFlat / Ant-v5 env.step ratio" in (tmp_path / "env_throughput.txt").read_text()
