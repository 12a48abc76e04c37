"""benchmarks/throughput.py --smoke measures all four algorithms side by side and writes its report."""

import json
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3 import TD3

from sb3_cem import CEMTD3, adam_step

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

import throughput  # noqa: E402


def run_smoke(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "benchmarks/throughput.py", "--smoke", *extra, "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_throughput_smoke_reports_rates_ratios_and_flops(tmp_path):
    result = run_smoke(tmp_path)
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "throughput.json").read_text())
    algorithms = report["algorithms"]
    suffixes = (
        "",
        "_batched",
        "_batched_bf16",
        "_sequential_medium",
        "_batched_medium",
        "_sequential_no_flush",
        "_batched_bf16_no_flush",
    )
    cem_columns = {f"{algo}{suffix}" for algo in ("cem_td3", "cem_ddpg") for suffix in suffixes}
    assert set(algorithms) == {"td3", "ddpg", "td3_flush", "td3_medium"} | cem_columns
    for name, summary in algorithms.items():
        assert summary["env_steps_per_s"] > 0 and summary["updates_per_s"] > 0, name
        assert 0 < summary["update_gflops"] and 0 < summary["fraction_of_matmul_peak"] < 1, name
    assert 0 < algorithms["cem_td3_batched_bf16"]["fraction_of_bf16_matmul_peak"] < 1
    # SB3's TD3: one critic update per env step and an actor update every second one.
    assert algorithms["td3"]["updates_per_env_step"] == 1.5
    assert algorithms["ddpg"]["updates_per_env_step"] == 2.0
    # CEM-RL's reference budget with n_grad of pop_size 2 = 1: steps critic + steps actor updates per generation,
    # whatever the schedule (a batched step of n_grad actors counts n_grad updates).
    for name in cem_columns:
        assert algorithms[name]["updates_per_env_step"] == 2.0, name
    # The peaks: medians of one reading before the models and one after each of the smoke run's 2 rounds.
    samples = report["matmul_peak_samples_gflops"]
    assert len(samples["fp32"]) == len(samples["bf16"]) == 3
    assert report["matmul_peak_gflops_fp32_256x400x300"] == statistics.median(samples["fp32"])
    assert report["matmul_peak_gflops_bf16_256x400x300"] == statistics.median(samples["bf16"])
    ratio = algorithms["cem_td3"]["env_steps_per_s"] / algorithms["td3"]["env_steps_per_s"]
    assert report["ratios"]["cem_td3/td3"] == ratio
    against_sb3 = {f"{name}/{'td3' if 'td3' in name else 'ddpg'}" for name in cem_columns | {"td3_flush", "td3_medium"}}
    against_td3_medium = {f"cem_td3{suffix}/td3_medium" for suffix in ("_sequential_medium", "_batched_medium")}
    # CEM-TD3's flushing columns also against TD3 with subnormals flushed; the _no_flush ones only against td3.
    against_td3_flush = {f"cem_td3{suffix}/td3_flush" for suffix in ("", "_batched", "_batched_bf16")}
    assert set(report["ratios"]) == against_sb3 | against_td3_medium | against_td3_flush
    flops = report["flops_per_update"]
    assert flops["2_critics"]["critic"] > flops["1_critics"]["critic"] > 0
    assert flops["2_critics"]["actor"] > 0 and flops["1_critics"]["actor"] > 0
    # Counted on SB3's TD3 and on our model: the same critic update arithmetic.
    assert report["flops_per_update_by_column"]["cem_td3"]["critic"] == flops["2_critics"]["critic"]
    # The batched actor update skips the critic's weight gradients: fewer FLOPs than the sequential one.
    by_column = report["flops_per_update_by_column"]
    assert by_column["cem_td3_batched"]["actor"] < by_column["cem_td3"]["actor"]
    assert by_column["cem_td3_batched"]["critic"] == by_column["cem_td3"]["critic"]
    # bf16 does the same arithmetic as fp32: counted the same, oneDNN's fused linear layers included.
    for algo in ("cem_td3", "cem_ddpg"):
        assert by_column[f"{algo}_batched_bf16"] == by_column[f"{algo}_batched"], algo
    assert "cem_td3/td3 env steps/s" in (tmp_path / "throughput.txt").read_text()
    assert all(report["held_memory_mib"][name] > 0 for name in algorithms)


@pytest.mark.parametrize("algo", [TD3, CEMTD3])
def test_held_memory_counts_the_replay_buffer_once_and_the_networks(algo):
    def held(buffer_size: int) -> float:
        model = algo("MlpPolicy", "Pendulum-v1", buffer_size=buffer_size, policy_kwargs=dict(net_arch=[32, 32]))
        return throughput.held_memory_mib(model), model

    small, model = held(1000)
    large, _ = held(101_000)
    buffer = sum(array.nbytes for array in vars(model.replay_buffer).values() if isinstance(array, np.ndarray))
    per_transition = buffer / 1000
    assert (large - small) * 2**20 == pytest.approx(100_000 * per_transition)
    parameters = sum(p.numel() * p.element_size() for p in model.policy.parameters())
    # Networks (actor, critic and their targets) and the replay buffer, at least; never counted twice.
    assert small * 2**20 >= buffer + parameters
    assert small * 2**20 < 2 * (buffer + parameters) + 10 * parameters


@pytest.mark.parametrize("argument, message", [(["--rounds", "0"], "--rounds=0"), (["--variants", "fast"], "--variants=fast")])
def test_throughput_rejects_bad_arguments_with_exit_status_2(argument, message):
    result = subprocess.run([sys.executable, "benchmarks/throughput.py", *argument], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 2 and message in result.stderr


def test_throughput_medium_variants_add_a_td3_column_under_the_same_precision(tmp_path):
    variants = "sequential_medium,batched_medium"
    result = run_smoke(tmp_path, "--variants", variants)
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "throughput.json").read_text())
    medium_columns = {f"{algo}_{variant}" for algo in ("cem_td3", "cem_ddpg") for variant in variants.split(",")}
    assert set(report["algorithms"]) == {"td3", "ddpg", "td3_flush", "td3_medium"} | medium_columns
    assert report["algorithms"]["td3_medium"]["updates_per_env_step"] == 1.5
    speed = {name: summary["env_steps_per_s"] for name, summary in report["algorithms"].items()}
    assert report["ratios"]["td3_medium/td3"] == speed["td3_medium"] / speed["td3"]
    assert report["ratios"]["cem_td3_batched_medium/td3_medium"] == speed["cem_td3_batched_medium"] / speed["td3_medium"]
    assert "cem_ddpg_batched_medium/td3_medium" not in report["ratios"]


def test_update_meter_counts_sb3_updates_by_their_own_optimizers_hooks():
    td3 = TD3("MlpPolicy", "Pendulum-v1", learning_starts=10, policy_kwargs=dict(net_arch=[8, 8]))
    meter = throughput.UpdateMeter(td3, "train")
    td3.learn(30)
    # TD3 trains from step 11 on: one critic update per env step, an actor update every policy_delay (2).
    assert (meter.critic_updates, meter.actor_updates) == (20, 10)
    assert meter.update_seconds > 0


def test_throughput_run_leaves_the_batched_phase_on_its_direct_adam_step(tmp_path, monkeypatch):
    # A global optimizer step hook (as the benchmark once registered to count TD3's updates) would send the
    # batched phase's Adam steps through optimizer.step(), so as not to skip it: a slower path than users get.
    seen, real_check = [], adam_step.has_global_step_hooks

    def spy() -> bool:
        seen.append(real_check())
        return seen[-1]

    monkeypatch.setattr(adam_step, "has_global_step_hooks", spy)
    throughput.main(["--smoke", "--variants", "batched", "--out", str(tmp_path)])
    assert seen and not any(seen)
