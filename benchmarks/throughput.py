"""
Training speed of SB3's TD3 and DDPG and of our CEMTD3 and CEMDDPG on QuadrupedFlat-v0, as ratios in one run.

All four use the same networks (400-300) and batch size (100, CEM-RL's), each at its default gradient budget
(TD3/DDPG: one critic update per env step, actor every policy_delay; CEM-RL: the reference budget). CEMTD3 and
CEMDDPG run in the variants named by ``--variants``: ``sequential`` (the reference's schedule in fp32, columns
``cem_td3`` and ``cem_ddpg``), ``batched`` (``gradient_schedule="batched"``) and ``batched_bf16`` (the same with
``update_dtype="bfloat16"``), ``sequential_medium`` and ``batched_medium`` (``matmul_precision="medium"``: oneDNN
computes the float32 matmuls in bf16), ``sequential_no_flush`` and ``batched_bf16_no_flush``
(``flush_denormal=False``: subnormal floats computed as such during the gradient steps, as torch does by
default; every other variant flushes them, CEMTD3's default), columns ``cem_td3_<variant>``. SB3's TD3 runs as
SB3 runs it (column ``td3``) and also with subnormals flushed during its whole run (``td3_flush``) and, with a
``medium`` variant, with that and ``torch.set_float32_matmul_precision("medium")`` (``td3_medium``), so that
the ratios against a TD3 given the same settings are in the report too. Each model is
first trained past ``learning_starts``, then measured in interleaved rounds (TD3, DDPG, CEMTD3, CEMDDPG, TD3, ...)
so that machine drift cancels; medians over rounds. One round is ``--chunk-steps`` env steps for TD3/DDPG and one
generation for CEM-RL.

Reported per algorithm: env steps/s, gradient updates/s (critic and actor optimizer steps), the achieved GFLOP/s
inside the updates (FLOPs per update counted by ``torch.utils.flop_counter`` on SB3's own TD3 update, the same
arithmetic CEM-RL's sequential schedule does per update; the batched schedule's updates are counted on the model
itself, as they skip the critic's weight gradients in the actor phase), against the machine's fp32 matmul peak
measured here (bf16 variants also against the bf16 peak), the memory each model holds (networks, optimizer
states, replay buffer, CEM state) and the peak RSS of the whole run.

    python benchmarks/throughput.py                     # writes benchmarks/results/throughput.{txt,json}
    python benchmarks/throughput.py --smoke --out /tmp/x   # seconds, tiny networks, for the tests
"""

import argparse
import contextlib
import json
import math
import os
import platform
import resource
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DDPG, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import VecEnv
from torch.utils.flop_counter import FlopCounterMode, register_flop_formula

import quadruped_env  # noqa: F401  (registers the ids)
from sb3_cem import CEMDDPG, CEMTD3
from sb3_cem.batched import MKLDNN_FUSED_LINEAR, MinibatchStream
from sb3_cem.precision import float32_matmul_precision, flush_denormals


def fused_linear_flops(x_shape: tuple[int, ...], w_shape: tuple[int, ...], *args: Any, **kwargs: Any) -> int:
    """
    FLOPs of oneDNN's fused linear (``torch.ops.mkldnn._linear_pointwise``, which the batched bf16 phases call and
    ``FlopCounterMode`` does not know): those of the matmul, as torch counts ``addmm`` (bias and ReLU not counted).

    :param x_shape: the input's shape ``(..., in)``
    :param w_shape: the weight's shape ``(out, in)``
    :param args: the other arguments (bias, post-op)
    :param kwargs: ``out_shape``
    :return: ``2 * rows * in * out``
    """
    return 2 * math.prod(x_shape[:-1]) * x_shape[-1] * w_shape[0]


if MKLDNN_FUSED_LINEAR is not None:
    register_flop_formula(MKLDNN_FUSED_LINEAR)(fused_linear_flops)

ALGORITHMS = {"td3": TD3, "ddpg": DDPG, "cem_td3": CEMTD3, "cem_ddpg": CEMDDPG}
# CEM-RL variants: constructor arguments; "sequential" keeps the plain column names cem_td3 / cem_ddpg.
VARIANTS = {
    "sequential": {"gradient_schedule": "sequential"},
    "batched": {"gradient_schedule": "batched"},
    "batched_bf16": {"gradient_schedule": "batched", "update_dtype": "bfloat16"},
    "sequential_medium": {"gradient_schedule": "sequential", "matmul_precision": "medium"},
    "batched_medium": {"gradient_schedule": "batched", "matmul_precision": "medium"},
    "sequential_no_flush": {"gradient_schedule": "sequential", "flush_denormal": False},
    "batched_bf16_no_flush": {"gradient_schedule": "batched", "update_dtype": "bfloat16", "flush_denormal": False},
}
# SB3 columns run with torch's settings changed: the float32 matmul precision, flushing of subnormals.
SB3_SETTINGS = {
    "td3": ("highest", False),
    "ddpg": ("highest", False),
    "td3_flush": ("highest", True),
    "td3_medium": ("medium", True),
}


def sb3_settings(name: str) -> contextlib.ExitStack:
    """
    :param name: a column name
    :return: a context that applies the column's torch settings (SB3 columns; CEM-RL sets its own)
    """
    stack = contextlib.ExitStack()
    if name in SB3_SETTINGS:
        precision, flush = SB3_SETTINGS[name]
        stack.enter_context(float32_matmul_precision(precision))
        stack.enter_context(flush_denormals(flush))
    return stack


def column(algorithm: str, variant: str) -> str:
    """
    :param algorithm: cem_td3 or cem_ddpg
    :param variant: key of :data:`VARIANTS`
    :return: the name of its column in the report
    """
    return algorithm if variant == "sequential" else f"{algorithm}_{variant}"


def baseline(name: str) -> str:
    """:param name: a column name; :return: the SB3 algorithm it is compared with (td3 or ddpg)"""
    return "td3" if name.startswith(("cem_td3", "td3")) else "ddpg"


def compared_pairs(columns: list[str]) -> list[tuple[str, str]]:
    """
    :param columns: the report's column names
    :return: (column, reference) pairs whose env steps/s ratio is reported: every column but the SB3 baselines
        against its SB3 baseline, and CEM-TD3's columns also against the TD3 column with the same settings:
        ``td3_medium`` for the medium-precision ones, ``td3_flush`` for the others that flush subnormals
    """
    pairs = [(name, baseline(name)) for name in columns if name not in ("td3", "ddpg")]
    for name in columns:
        if not name.startswith("cem_td3") or name.endswith("_no_flush"):
            continue
        reference = "td3_medium" if name.endswith("_medium") else "td3_flush"
        if reference in columns:
            pairs.append((name, reference))
    return pairs


def held_memory_mib(model: BaseAlgorithm) -> float:
    """
    Memory the model holds in arrays and tensors: networks, optimizer states, replay buffer, CEM state, scratch
    buffers of the batched schedule (the environment excluded). Counted from the objects' sizes, not from the
    process's RSS, which the allocator makes noisy (it even shrinks when freed pages are returned).

    :param model: a trained model
    :return: bytes allocated, in MiB (allocated, not necessarily touched: numpy commits pages lazily)
    """
    seen: set[int] = set()
    storages: set[int] = set()
    total = 0

    def visit(value: Any) -> None:
        nonlocal total
        if id(value) in seen or isinstance(value, VecEnv | gym.Env | Logger | str | bytes | int | float):
            return
        seen.add(id(value))
        if isinstance(value, np.ndarray):
            total += value.nbytes if value.base is None else 0
        elif isinstance(value, th.Tensor):
            storage = value.untyped_storage()
            if storage.data_ptr() not in storages:
                storages.add(storage.data_ptr())
                total += storage.nbytes()
        elif isinstance(value, th.optim.Optimizer):
            visit(value.state)
        elif isinstance(value, dict):
            for item in value.values():
                visit(item)
        elif isinstance(value, list | tuple | set):
            for item in value:
                visit(item)
        elif hasattr(value, "__dict__") and not isinstance(value, type):
            visit(vars(value))

    visit({key: value for key, value in vars(model).items() if key not in ("env", "_vec_normalize_env")})
    return total / 2**20


def matmul_peak_gflops(
    size: tuple[int, int, int] = (256, 400, 300), seconds: float = 1.0, dtype: th.dtype = th.float32
) -> float:
    """
    :param size: (m, k, n) of the matmul timed
    :param seconds: time spent measuring
    :param dtype: its dtype
    :return: the median GFLOP/s of repeated ``m x k @ k x n`` matmuls, at the current torch thread count
    """
    m, k, n = size
    a, b = th.randn(m, k, dtype=dtype), th.randn(k, n, dtype=dtype)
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
        # TD3's train() increments _n_updates first, then updates the actor when _n_updates % policy_delay == 0.
        probe._n_updates = n_updates_before
        with FlopCounterMode(display=False) as counter:
            probe.train(gradient_steps=1, batch_size=batch_size)
        return float(counter.get_total_flops())

    critic_only = counted(0)
    critic_and_actor = counted(1)
    return critic_only, critic_and_actor - critic_only


def cem_flops_per_update(model: CEMTD3) -> tuple[float, float]:
    """
    FLOPs of one critic update and of one actor update as a CEM-RL model does them, counted on the model itself
    (call after measuring: it does one critic update and one round of actor updates).

    :param model: a warmed-up CEMTD3 / CEMDDPG
    :return: (critic update FLOPs, actor update FLOPs)
    """
    individuals = th.as_tensor(model.cem.ask()[: model.n_grad].astype("float32"))
    with FlopCounterMode(display=False) as critic_counter:
        if model._batched_phase is None:
            model._critic_update()
        else:
            stream = MinibatchStream(model.replay_buffer, model.batch_size, None)
            model._batched_phase.train_critic(individuals[0], 1, stream, 1)
    with FlopCounterMode(display=False) as actor_counter:
        if model._batched_phase is None:
            model._actor_update(th.optim.Adam(model._rl_actor.parameters()))
            n_actor_updates = 1
        else:
            stream = MinibatchStream(model.replay_buffer, model.batch_size, None)
            model._batched_phase.train_actors(individuals, 1, stream, th.optim.Adam, lr=1e-3)
            n_actor_updates = model.n_grad
    return float(critic_counter.get_total_flops()), actor_counter.get_total_flops() / n_actor_updates


class UpdateMeter:
    """
    Counts optimizer steps (critic and actor apart) and the wall time spent inside a model's update method.

    SB3's models are counted by step hooks on their own two optimizers; CEM-RL's from the model's own counters
    (a batched step is n_grad updates). No global hook (``register_optimizer_step_post_hook``): with one, the
    batched schedule's ``FusedAdamStep`` would take ``optimizer.step()`` so as not to skip it, and the run
    would measure that slower path instead of the one users get (ad hoc, 2026-12-15: ~4% per generation).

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
        if not isinstance(model, CEMTD3):
            for optimizer in (model.critic.optimizer, model.actor.optimizer):
                optimizer.register_step_post_hook(lambda stepped, *_: self.count(stepped))

    def count(self, optimizer: th.optim.Optimizer) -> None:
        """:param optimizer: the SB3 model's optimizer that just stepped"""
        if optimizer is self.model.critic.optimizer:
            self.critic_updates += 1
        else:
            self.actor_updates += 1

    def read_model_counters(self) -> None:
        """Take CEM-RL's update counts from the model (a no-op for SB3's, counted by the hooks)."""
        if isinstance(self.model, CEMTD3):
            self.critic_updates, self.actor_updates = self.model._n_critic_updates, self.model._n_actor_updates


def make_model(name: str, args: argparse.Namespace, variant: str = "sequential") -> BaseAlgorithm:
    """
    :param name: key of :data:`ALGORITHMS`
    :param args: the command line
    :param variant: key of :data:`VARIANTS` (CEM-RL only)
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
        kwargs.update(VARIANTS[variant])
    # No early termination on a fall: every episode lasts episode_length steps, so every CEM-RL generation has
    # pop_size * episode_length steps and its gradient budget is exactly (1 + n_grad) updates per env step
    # (with falls it is steps(previous generation) / steps(this one) times that, which drifts between rounds).
    env = gym.make("QuadrupedFlat-v0", episode_length=args.episode_length, terminate_when_fallen=False)
    return ALGORITHMS[name]("MlpPolicy", env, **kwargs)


def measure_round(model: BaseAlgorithm, meter: UpdateMeter, name: str, chunk_steps: int) -> dict[str, float]:
    """
    :param model: a warmed-up model
    :param meter: its update meter
    :param name: key of :data:`ALGORITHMS`
    :param chunk_steps: env steps of one round for TD3 / DDPG (CEM-RL runs one generation)
    :return: env steps, updates and seconds of this round
    """
    meter.read_model_counters()
    steps_before, critic_before, actor_before = model.num_timesteps, meter.critic_updates, meter.actor_updates
    update_seconds_before = meter.update_seconds
    target = model.num_timesteps + (1 if name.startswith("cem_") else chunk_steps)
    start = time.perf_counter()
    model.learn(target - model.num_timesteps, reset_num_timesteps=False)
    seconds = time.perf_counter() - start
    meter.read_model_counters()
    return {
        "env_steps": model.num_timesteps - steps_before,
        "critic_updates": meter.critic_updates - critic_before,
        "actor_updates": meter.actor_updates - actor_before,
        "seconds": seconds,
        "update_seconds": meter.update_seconds - update_seconds_before,
    }


def summarise(
    rounds: list[dict[str, float]], flops: tuple[float, float], peak: float, bf16_peak: float | None = None
) -> dict[str, float]:
    """
    :param rounds: what :func:`measure_round` returned, per round
    :param flops: FLOPs of one critic update and one actor update
    :param peak: the machine's fp32 matmul peak (GFLOP/s)
    :param bf16_peak: its bf16 matmul peak, for a model computing in bf16 (None otherwise)
    :return: medians over rounds of the rates
    """
    critic_flops, actor_flops = flops

    def median(values: list[float]) -> float:
        return float(statistics.median(values))

    gflops = [
        (r["critic_updates"] * critic_flops + r["actor_updates"] * actor_flops) / max(r["update_seconds"], 1e-9) / 1e9
        for r in rounds
    ]
    summary = {
        "env_steps_per_s": median([r["env_steps"] / r["seconds"] for r in rounds]),
        "updates_per_s": median([(r["critic_updates"] + r["actor_updates"]) / r["seconds"] for r in rounds]),
        "updates_per_env_step": median([(r["critic_updates"] + r["actor_updates"]) / r["env_steps"] for r in rounds]),
        "update_time_fraction": median([r["update_seconds"] / r["seconds"] for r in rounds]),
        "update_gflops": median(gflops),
        "fraction_of_matmul_peak": median(gflops) / peak,
        "env_steps_measured": float(sum(r["env_steps"] for r in rounds)),
    }
    if bf16_peak is not None:
        summary["fraction_of_bf16_matmul_peak"] = median(gflops) / bf16_peak
    return summary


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
    parser.add_argument(
        "--variants",
        default=",".join(VARIANTS),
        help=f"comma-separated CEM-RL variants to measure, of {', '.join(VARIANTS)}",
    )
    parser.add_argument("--smoke", action="store_true", help="tiny run for the test suite")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results", help="folder for the results")
    args = parser.parse_args(argv)
    if args.smoke:
        args.rounds, args.chunk_steps, args.learning_starts = 2, 100, 200
        args.net_arch, args.pop_size, args.episode_length, args.buffer_size = [32, 32], 2, 50, 10_000
        args.threads = 1  # two threads on a busy 2-core machine can be 10x slower (OpenMP contention)
    args.variants = [variant for variant in args.variants.split(",") if variant]
    unknown = [variant for variant in args.variants if variant not in VARIANTS]
    if unknown or not args.variants:
        parser.error(f"--variants={','.join(args.variants)}: choose among {', '.join(VARIANTS)}")
    for name in ("rounds", "chunk_steps", "batch_size", "threads", "pop_size", "episode_length"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')}={getattr(args, name)} must be >= 1")
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    th.set_num_threads(args.threads)
    # The peaks are measured before the models and again after every round, and their medians used: on a
    # shared machine one 2 s reading drifted by 20% between runs, which moved the "of peak" column as much.
    peak_seconds = 0.2 if args.smoke else 2.0
    peak_samples = {"fp32": [matmul_peak_gflops(seconds=peak_seconds)]}
    peak_samples["bf16"] = [matmul_peak_gflops(seconds=peak_seconds, dtype=th.bfloat16)]
    flops = {n_critics: flops_per_update(args.net_arch, args.batch_size, n_critics) for n_critics in (1, 2)}

    columns = {"td3": ("td3", None), "ddpg": ("ddpg", None), "td3_flush": ("td3", None)}
    if any(VARIANTS[variant].get("matmul_precision") == "medium" for variant in args.variants):
        columns["td3_medium"] = ("td3", None)
    for variant in args.variants:
        for algorithm in ("cem_td3", "cem_ddpg"):
            columns[column(algorithm, variant)] = (algorithm, variant)
    models, meters = {}, {}
    for name, (algorithm, variant) in columns.items():
        models[name] = make_model(algorithm, args, variant or "sequential")
        meters[name] = UpdateMeter(models[name], "_improve_by_gradient" if name.startswith("cem_") else "train")
        # Warm up past learning_starts; CEM-RL also needs one generation with gradient steps done.
        with sb3_settings(name):
            models[name].learn(args.learning_starts)
        if name.startswith("cem_"):
            models[name].learn(1, reset_num_timesteps=False)

    rounds: dict[str, list[dict[str, float]]] = {name: [] for name in columns}
    for _ in range(args.rounds):
        for name, model in models.items():
            with sb3_settings(name):
                rounds[name].append(measure_round(model, meters[name], name, args.chunk_steps))
        peak_samples["fp32"].append(matmul_peak_gflops(seconds=peak_seconds))
        peak_samples["bf16"].append(matmul_peak_gflops(seconds=peak_seconds, dtype=th.bfloat16))
    peak, bf16_peak = statistics.median(peak_samples["fp32"]), statistics.median(peak_samples["bf16"])

    model_flops = {
        name: cem_flops_per_update(model) if isinstance(model, CEMTD3) else flops[2 if name.startswith("td3") else 1]
        for name, model in models.items()
    }
    summary = {
        name: summarise(rounds[name], model_flops[name], peak, bf16_peak if name.endswith(("bf16", "medium")) else None)
        for name in columns
    }
    result = {
        "command": " ".join(["python", "benchmarks/throughput.py", *(argv if argv is not None else sys.argv[1:])]),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {th.__version__}",
        "torch_threads": args.threads,
        "settings": {key: value for key, value in vars(args).items() if key not in ("out", "smoke")},
        "matmul_peak_gflops_fp32_256x400x300": peak,
        "matmul_peak_gflops_bf16_256x400x300": bf16_peak,
        "matmul_peak_samples_gflops": peak_samples,
        "flops_per_update": {f"{n}_critics": {"critic": c, "actor": a} for n, (c, a) in flops.items()},
        "flops_per_update_by_column": {name: {"critic": c, "actor": a} for name, (c, a) in model_flops.items()},
        "algorithms": summary,
        "held_memory_mib": {name: held_memory_mib(model) for name, model in models.items()},
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "ratios": {
            f"{name}/{reference}": summary[name]["env_steps_per_s"] / summary[reference]["env_steps_per_s"]
            for name, reference in compared_pairs(list(columns))
        },
        "rounds": rounds,
    }
    write_report(result, args.out)
    return result


def write_report(result: dict, out: Path) -> None:
    """
    :param result: what :func:`main` measured
    :param out: folder for throughput.txt and throughput.json
    """
    samples = result["matmul_peak_samples_gflops"]
    lines = [
        f"# {result['command']}",
        f"# {result['machine']}, {result['torch_threads']} torch threads; settings {result['settings']}",
        f"matmul peak (256x400x300), median of {len(samples['fp32'])} readings (before and after each round):"
        f" fp32 {result['matmul_peak_gflops_fp32_256x400x300']:.1f} GFLOP/s"
        f" ({min(samples['fp32']):.0f}..{max(samples['fp32']):.0f}),"
        f" bf16 {result['matmul_peak_gflops_bf16_256x400x300']:.1f} GFLOP/s"
        f" ({min(samples['bf16']):.0f}..{max(samples['bf16']):.0f})",
        f"{'algorithm':<27} {'env steps/s':>12} {'updates/s':>10} {'upd/step':>9} {'in updates':>10} {'GFLOP/s':>8}"
        f" {'of fp32 peak':>12} {'of bf16 peak':>12} {'held MiB':>9}",
    ]
    for name, s in result["algorithms"].items():
        bf16 = f"{s['fraction_of_bf16_matmul_peak']:12.0%}" if "fraction_of_bf16_matmul_peak" in s else f"{'':>12}"
        lines.append(
            f"{name:<27} {s['env_steps_per_s']:12.1f} {s['updates_per_s']:10.1f} {s['updates_per_env_step']:9.2f}"
            f" {s['update_time_fraction']:10.0%} {s['update_gflops']:8.1f} {s['fraction_of_matmul_peak']:12.0%}"
            f" {bf16} {result['held_memory_mib'][name]:9.0f}"
        )
    lines += [f"{ratio} env steps/s: {value:.2f}" for ratio, value in result["ratios"].items()]
    lines.append(f"peak RSS of the whole run: {result['peak_rss_mib']:.0f} MiB")
    print("\n".join(lines))
    out.mkdir(parents=True, exist_ok=True)
    (out / "throughput.txt").write_text("\n".join(lines) + "\n")
    (out / "throughput.json").write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
