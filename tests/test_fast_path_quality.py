"""benchmarks/fast_path_quality.py --smoke compares the fast path with the reference one and resumes."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PATHS = {"sequential_fp32", "batched_fp32", "batched_bf16", "sequential_medium", "batched_medium"}
ENVS = {"Pendulum-v1", "QuadrupedFlat-v0"}


def run_smoke(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "benchmarks/fast_path_quality.py", "--smoke", "--out", str(out), *extra],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_quality_smoke_scores_every_path_and_env_then_resumes_without_retraining(tmp_path):
    first = run_smoke(tmp_path)
    assert first.returncode == 0, first.stderr
    report = json.loads((tmp_path / "fast_path_quality.json").read_text())
    assert {(run["env"], run["path"]) for run in report["runs"].values()} == {(e, p) for e in ENVS for p in PATHS}
    assert len(report["trained_now"]) == len(ENVS) * len(PATHS)
    for env_id in ENVS:
        summary = report["summary"][env_id]
        assert set(summary) == PATHS
        assert isinstance(summary["batched_bf16"]["within_reference_seed_spread"], bool)
        assert "within_reference_seed_spread" not in summary["sequential_fp32"]
    assert "in spread" in (tmp_path / "fast_path_quality.txt").read_text()

    second = run_smoke(tmp_path)
    assert second.returncode == 0, second.stderr
    resumed = json.loads((tmp_path / "fast_path_quality.json").read_text())
    assert resumed["trained_now"] == []
    assert resumed["runs"] == report["runs"]


def test_quality_rejects_bad_arguments_with_exit_status_2(tmp_path):
    result = run_smoke(tmp_path, "--threads", "0")
    assert result.returncode == 2 and "--threads=0" in result.stderr


def test_quality_net_arch_sets_every_env_network_and_a_results_file_keeps_one_set_of_budgets(tmp_path):
    first = run_smoke(tmp_path, "--envs", "Pendulum-v1", "--paths", "sequential_fp32", "--net-arch", "8", "4")
    assert first.returncode == 0, first.stderr
    report = json.loads((tmp_path / "fast_path_quality.json").read_text())
    assert all(budget["policy_kwargs"]["net_arch"] == [8, 4] for budget in report["budgets"].values())
    before = (tmp_path / "fast_path_quality.json").read_bytes()

    mixed = run_smoke(tmp_path, "--envs", "Pendulum-v1", "--paths", "batched_fp32")
    assert mixed.returncode == 2
    assert "choose another --out" in mixed.stderr and "[8, 4]" in mixed.stderr
    assert (tmp_path / "fast_path_quality.json").read_bytes() == before


def test_quality_rejects_a_zero_layer_width(tmp_path):
    result = run_smoke(tmp_path, "--net-arch", "64", "0")
    assert result.returncode == 2 and "--net-arch=64 0" in result.stderr
