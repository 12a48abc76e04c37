"""
Training speed of SB3's TD3 and DDPG and of our CEMTD3 and CEMDDPG on QuadrupedFlat-v0, as ratios in one run.

All four use the same networks (400-300) and batch size (100, CEM-RL's), each at its default gradient budget
(TD3/DDPG: one critic update per env step, actor every policy_delay; CEM-RL: the reference budget). Each model is
first trained past ``learning_starts``, then measured in interleaved rounds (TD3, DDPG, CEMTD3, CEMDDPG, TD3, ...)
so that machine drift cancels; medians over rounds. One round is ``--chunk-steps`` env steps for TD3/DDPG and one
generation for CEM-RL.

Reported per algorithm: env steps/s, gradient updates/s (critic and actor optimizer steps), the achieved GFLOP/s
inside the updates (FLOPs per update counted by ``torch.utils.flop_counter`` on SB3's own TD3 update, the same
arithmetic CEM-RL does per update), against the machine's fp32 matmul peak measured here, and memory.

    python benchmarks/throughput.py                     # writes benchmarks/results/throughput.{txt,json}
    python benchmarks/throughput.py --smoke --out /tmp/x   # seconds, tiny networks, for the tests
"""

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3 import DDPG, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from torch.optim.optimizer import register_optimizer_step_post_hook
from torch.utils.flop_counter import FlopCounterMode

import quadruped_env  # noqa: F401  (registers the ids)
from sb3_cem import CEMDDPG, CEMTD3

ALGORITHMS = {"td3": TD3, "ddpg": DDPG, "cem_td3": CEMTD3, "cem_ddpg": CEMDDPG}
RATIOS = (("cem_td3", "td3"), ("cem_ddpg", "ddpg"))


def rss_mib() -> float:
    """:return: this process's resident memory now (MiB)"""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def matmul_peak_gflops(size: tuple[int, int, int] = (256, 400, 300), seconds: float = 1.0) -> float:
    """
    :param size: (m, k, n) of the fp32 matmul timed
    :param seconds: time spent measuring
    :return: the median GFLOP/s of repeated ``m x k @ k x n`` fp32 matmuls, at the current torch thread count
    """
    m, k, n = size
    a, b = th.randn(m, k), th.randn(k, n)
    for _ in range(50):
        a @ b
    rates = []
    deadline = time.perf_counter() + seconds
    while time.perf_counter() < deadline:
        start = time.perf_counter()
        for _ in range(20):
            a @ b
        rates.append(20 * 2 * m * k * n / (time.perf_counter() - start) / 1e9)
    return statistics.median(rates)


def flops_per_update(net_arch: list[int], batch_size: int, n_critics: int) -> tuple[float, float]:
    """
    FLOPs of one critic update and of one actor update, counted on SB3's TD3 ``train()`` on QuadrupedFlat-v0.

    :param net_arch: hidden layers of actor and critic
    :param batch_size: minibatch size
    :param n_critics: 2 for TD3 / CEM-TD3, 1 for DDPG / CEM-DDPG
    :return: (critic update FLOPs, actor update FLOPs)
    """
    probe = TD3(
        "MlpPolicy",
        gym.make("QuadrupedFlat-v0"),
        policy_kwargs={"net_arch": net_arch, "n_critics": n_critics},
        buffer_size=2 * batch_size,
        learning_starts=0,
        batch_size=batch_size,
        policy_delay=2,
    )
    probe.learn(batch_size + 1)

    def counted(n_updates_before: int) -> float:
        probe._n_updates = n_updates_before  # TD3 updates the actor when _n_updates % policy_delay == 0
        with FlopCounterMode(display=False) as counter:
            probe.train(gradient_steps=1, batch_size=batch_size)
        return float(counter.get_total_flops())

    critic_only = counted(1)
    critic_and_actor = counted(0)
    return critic_only, critic_and_actor - critic_only


class UpdateMeter:
    """
    Counts optimizer steps (critic and actor apart) and the wall time spent inside a model's update method.

    :param model: the algorithm to watch
    :param update_method: name of the method that holds all its gradient updates
    """

    def __init__(self, model: BaseAlgorithm, update_method: str):
        self.model = model
        self.critic_updates = 0
        self.actor_updates = 0
        self.update_seconds = 0.0
        original = getattr(model, update_method)

        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.update_seconds += time.perf_counter() - start

        setattr(model, update_method, timed)

    def count(self, optimizer: th.optim.Optimizer) -> None:
        """:param optimizer: the optimizer that just stepped"""
        if optimizer is self.model.critic.optimizer:
            self.critic_updates += 1
        else:
            self.actor_updates += 1


def make_model(name: str, args: argparse.Namespace) -> BaseAlgorithm:
    """
    :param name: key of :data:`ALGORITHMS`
    :param args: the command line
    :return: the model, with the shared network, batch size and warm-up length
    """
    kwargs: dict[str, Any] = {
        "policy_kwargs": {"net_arch": args.net_arch},
        "batch_size": args.batch_size,
        "learning_starts": args.learning_starts,
        "buffer_size": args.buffer_size,
        "seed": 0,
    }
    if name.startswith("cem_"):
        kwargs["pop_size"] = args.pop_size
        kwargs["n_grad"] = args.pop_size // 2  # CEM-RL's default ratio (5 of 10)
    return ALGORITHMS[name]("MlpPolicy", gym.make("QuadrupedFlat-v0", episode_length=args.episode_length), **kwargs)


def measure_round(model: BaseAlgorithm, meter: UpdateMeter, name: str, chunk_steps: int) -> dict[str, float]:
    """
    :param model: a warmed-up model
    :param meter: its update meter
    :param name: key of :data:`ALGORITHMS`
    :param chunk_steps: env steps of one round for TD3 / DDPG (CEM-RL runs one generation)
    :return: env steps, updates and seconds of this round
    """
    steps_before, critic_before, actor_before = model.num_timesteps, meter.critic_updates, meter.actor_updates
    update_seconds_before = meter.update_seconds
    target = model.num_timesteps + (1 if name.startswith("cem_") else chunk_steps)
    start = time.perf_counter()
    model.learn(target - model.num_timesteps, reset_num_timesteps=False)
    seconds = time.perf_counter() - start
    return {
        "env_steps": model.num_timesteps - steps_before,
        "critic_updates": meter.critic_updates - critic_before,
        "actor_updates": meter.actor_updates - actor_before,
        "seconds": seconds,
        "update_seconds": meter.update_seconds - update_seconds_before,
    }


def summarise(name: str, rounds: list[dict[str, float]], flops: tuple[float, float], peak: float) -> dict[str, float]:
    """
    :param name: key of :data:`ALGORITHMS`
    :param rounds: what :func:`measure_round` returned, per round
    :param flops: FLOPs of one critic update and one actor update
    :param peak: the machine's matmul peak (GFLOP/s)
    :return: medians over rounds of the rates
    """
    critic_flops, actor_flops = flops

    def median(values: list[float]) -> float:
        return float(statistics.median(values))

    gflops = [
        (r["critic_updates"] * critic_flops + r["actor_updates"] * actor_flops) / max(r["update_seconds"], 1e-9) / 1e9
        for r in rounds
    ]
    return {
        "env_steps_per_s": median([r["env_steps"] / r["seconds"] for r in rounds]),
        "updates_per_s": median([(r["critic_updates"] + r["actor_updates"]) / r["seconds"] for r in rounds]),
        "updates_per_env_step": median([(r["critic_updates"] + r["actor_updates"]) / r["env_steps"] for r in rounds]),
        "update_time_fraction": median([r["update_seconds"] / r["seconds"] for r in rounds]),
        "update_gflops": median(gflops),
        "fraction_of_matmul_peak": median(gflops) / peak,
        "env_steps_measured": float(sum(r["env_steps"] for r in rounds)),
    }


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds; medians are reported")
    parser.add_argument("--chunk-steps", type=int, default=2000, help="env steps per round for TD3 and DDPG")
    parser.add_argument("--learning-starts", type=int, default=2000, help="warm-up env steps before measuring")
    parser.add_argument("--batch-size", type=int, default=100, help="minibatch size for all four")
    parser.add_argument("--net-arch", type=int, nargs="+", default=[400, 300], help="hidden layers for all four")
    parser.add_argument("--pop-size", type=int, default=10, help="CEM-RL population size")
    parser.add_argument("--episode-length", type=int, default=1000, help="QuadrupedFlat-v0 episode length")
    parser.add_argument("--buffer-size", type=int, default=300_000, help="replay buffer size for all four")
    parser.add_argument("--threads", type=int, default=th.get_num_threads(), help="torch threads")
    parser.add_argument("--smoke", action="store_true", help="tiny run for the test suite")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results", help="folder for the results")
    args = parser.parse_args(argv)
    if args.smoke:
        args.rounds, args.chunk_steps, args.learning_starts = 2, 100, 200
        args.net_arch, args.pop_size, args.episode_length, args.buffer_size = [32, 32], 2, 50, 10_000
    for name in ("rounds", "chunk_steps", "batch_size", "threads", "pop_size", "episode_length"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')}={getattr(args, name)} must be >= 1")
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    th.set_num_threads(args.threads)
    peak = matmul_peak_gflops(seconds=0.2 if args.smoke else 2.0)
    flops = {n_critics: flops_per_update(args.net_arch, args.batch_size, n_critics) for n_critics in (1, 2)}

    models, meters, memory = {}, {}, {}
    active: list[UpdateMeter] = []
    hook = register_optimizer_step_post_hook(lambda optimizer, *_: active[0].count(optimizer))
    for name in ALGORITHMS:
        before = rss_mib()
        models[name] = make_model(name, args)
        meters[name] = UpdateMeter(models[name], "_improve_by_gradient" if name.startswith("cem_") else "train")
        active[:] = [meters[name]]
        # Warm up past learning_starts; CEM-RL also needs one generation with gradient steps done.
        models[name].learn(args.learning_starts)
        if name.startswith("cem_"):
            models[name].learn(1, reset_num_timesteps=False)
        memory[name] = rss_mib() - before

    rounds: dict[str, list[dict[str, float]]] = {name: [] for name in ALGORITHMS}
    for _ in range(args.rounds):
        for name, model in models.items():
            active[:] = [meters[name]]
            rounds[name].append(measure_round(model, meters[name], name, args.chunk_steps))
    hook.remove()

    summary = {name: summarise(name, rounds[name], flops[2 if name in ("td3", "cem_td3") else 1], peak) for name in ALGORITHMS}
    result = {
        "command": " ".join(["python", "benchmarks/throughput.py", *(argv if argv is not None else sys.argv[1:])]),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {th.__version__}",
        "torch_threads": args.threads,
        "settings": {key: value for key, value in vars(args).items() if key not in ("out", "smoke")},
        "matmul_peak_gflops_fp32_256x400x300": peak,
        "flops_per_update": {f"{n}_critics": {"critic": c, "actor": a} for n, (c, a) in flops.items()},
        "algorithms": summary,
        "memory_growth_mib": memory,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "ratios": {f"{a}/{b}": summary[a]["env_steps_per_s"] / summary[b]["env_steps_per_s"] for a, b in RATIOS},
        "rounds": rounds,
    }
    write_report(result, args.out)
    return result


def write_report(result: dict, out: Path) -> None:
    """
    :param result: what :func:`main` measured
    :param out: folder for throughput.txt and throughput.json
    """
    lines = [
        f"# {result['command']}",
        f"# {result['machine']}, {result['torch_threads']} torch threads; settings {result['settings']}",
        f"fp32 matmul peak (256x400x300): {result['matmul_peak_gflops_fp32_256x400x300']:.1f} GFLOP/s",
        f"{'algorithm':<10} {'env steps/s':>12} {'updates/s':>10} {'upd/step':>9} {'in updates':>10} {'GFLOP/s':>8}"
        f" {'of peak':>8} {'memory MiB':>11}",
    ]
    for name, s in result["algorithms"].items():
        lines.append(
            f"{name:<10} {s['env_steps_per_s']:12.1f} {s['updates_per_s']:10.1f} {s['updates_per_env_step']:9.2f}"
            f" {s['update_time_fraction']:10.0%} {s['update_gflops']:8.1f} {s['fraction_of_matmul_peak']:8.0%}"
            f" {result['memory_growth_mib'][name]:11.0f}"
        )
    lines += [f"{ratio} env steps/s: {value:.2f}" for ratio, value in result["ratios"].items()]
    lines.append(f"peak RSS of the whole run: {result['peak_rss_mib']:.0f} MiB")
    print("\n".join(lines))
    out.mkdir(parents=True, exist_ok=True)
    (out / "throughput.txt").write_text("\n".join(lines) + "\n")
    (out / "throughput.json").write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
