"""
Where population rollouts on Ray (``rollout_workers``) pay on this machine: the wall time of a generation's
rollouts in-process against ``rollout_workers=N``, for populations of several sizes on envs of several step costs.

The envs: Pendulum-v1 with 200-step episodes, made slower by a busy wait of ``--step-costs`` milliseconds per
step (``CostlyPendulum-v1``, an env of this module; 0 is plain Pendulum), and QuadrupedFlat-v0 (1000-step episodes
of MuJoCo). Only rollouts are timed: ``learning_starts`` is beyond the run, so no generation has gradient steps.
Each (env, population size) is measured in interleaved rounds (in-process, Ray, in-process, ...) after one
generation of warm-up each (the Ray workers' start is reported apart), so that machine drift cancels; medians over
rounds, and their ratio.

    python benchmarks/ray_rollouts.py                   # writes benchmarks/results/ray_rollouts.{md,json}
    python benchmarks/ray_rollouts.py --smoke --out /tmp/x   # seconds, for the tests
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th

import quadruped_env  # noqa: F401  (registers QuadrupedFlat-v0)
from sb3_cem import CEMTD3

RESULTS = Path(__file__).resolve().parent / "results"
COSTLY_ID = "CostlyPendulum-v1"


class BusyStep(gym.Wrapper):
    """Pendulum whose every step also spins the CPU for ``step_cost_ms`` (a stand-in for a slower simulator)."""

    def __init__(self, env: gym.Env, step_cost_ms: float):
        super().__init__(env)
        self.step_cost = step_cost_ms / 1000

    def step(self, action):
        end = time.perf_counter() + self.step_cost
        while time.perf_counter() < end:
            pass
        return self.env.step(action)


def make_costly_pendulum(step_cost_ms: float = 0.0) -> gym.Env:
    """:return: Pendulum-v1 with a busy wait of ``step_cost_ms`` per step"""
    return BusyStep(gym.make("Pendulum-v1").unwrapped, step_cost_ms)


if COSTLY_ID not in gym.registry:
    gym.register(COSTLY_ID, entry_point=make_costly_pendulum, max_episode_steps=200)


def generation_seconds(model: CEMTD3, generations: int) -> float:
    """:return: the wall time of ``generations`` more generations of the model"""
    steps = model.num_timesteps
    start = time.perf_counter()
    while model.cem.generation < generations:
        model.learn(1, reset_num_timesteps=False)  # one generation: a generation is never cut short
    assert model.num_timesteps > steps
    return time.perf_counter() - start


def measure(env_id: str, env_kwargs: dict[str, Any], pop_size: int, workers: int, rounds: int) -> dict[str, Any]:
    """
    :param env_id: the env
    :param env_kwargs: its keyword arguments
    :param pop_size: population size
    :param workers: Ray actors of the Ray model
    :param rounds: measured generations per model, interleaved
    :return: the medians of both and their ratio, the Ray workers' start time
    """
    hyperparams = dict(pop_size=pop_size, n_grad=0, learning_starts=10**9, buffer_size=300_000, seed=0, verbose=0)
    hyperparams["policy_kwargs"] = dict(net_arch=[400, 300])
    models = {
        "in_process": CEMTD3("MlpPolicy", gym.make(env_id, **env_kwargs), **hyperparams),
        "ray": CEMTD3("MlpPolicy", gym.make(env_id, **env_kwargs), rollout_workers=workers, **hyperparams),
    }
    import ray

    start = time.perf_counter()
    # creating a Ray actor returns at once: wait until every worker process is up (Ray's built-in method)
    ray.get([handle.__ray_ready__.remote() for handle in models["ray"]._rollout_worker_handles()])
    worker_start = time.perf_counter() - start
    for model in models.values():
        generation_seconds(model, 1)  # warm-up: the Ray workers' first episode, the in-process env's reset
    times: dict[str, list[float]] = {name: [] for name in models}
    for round_index in range(rounds):
        for name, model in models.items():
            times[name].append(generation_seconds(model, round_index + 2))
    medians = {name: statistics.median(values) for name, values in times.items()}
    return {
        "env": env_id,
        "env_kwargs": env_kwargs,
        "pop_size": pop_size,
        "workers": workers,
        "steps_per_generation": models["ray"].num_timesteps // models["ray"].cem.generation,
        "median_seconds": medians,
        "speedup": medians["in_process"] / medians["ray"],
        "rounds": times,
        "worker_start_seconds": worker_start,
    }


def markdown(results: list[dict[str, Any]], command: str) -> str:
    """:return: the table of ``results``"""
    lines = [
        f"Command: `{command}`",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; torch threads 1 per process.",
        "",
        "| env | step cost (ms, busy wait) | population | Ray workers | env steps / generation | in-process s / generation"
        " | Ray s / generation | in-process / Ray |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        cost = r["env_kwargs"].get("step_cost_ms", "MuJoCo")
        lines.append(
            f"| {r['env']} | {cost} | {r['pop_size']} | {r['workers']} | {r['steps_per_generation']:,} "
            f"| {r['median_seconds']['in_process']:.2f} | {r['median_seconds']['ray']:.2f} | {r['speedup']:.2f} |"
        )
    starts = [r["worker_start_seconds"] for r in results]
    lines += ["", f"Starting the Ray workers took {min(starts):.1f}-{max(starts):.1f} s per model (not in the times)."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--step-costs", type=float, nargs="+", default=[0.0, 0.5, 2.0], help="ms of busy wait per step")
    parser.add_argument("--pop-sizes", type=int, nargs="+", default=[4, 10])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--no-quadruped", action="store_true", help="leave QuadrupedFlat-v0 out")
    parser.add_argument("--smoke", action="store_true", help="one tiny case, for the tests")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    cases = [(COSTLY_ID, {"step_cost_ms": cost}) for cost in args.step_costs]
    if not args.no_quadruped:
        cases.append(("QuadrupedFlat-v0", {}))
    if args.smoke:
        cases, args.pop_sizes, args.rounds = [(COSTLY_ID, {"step_cost_ms": 0.0, "max_episode_steps": 20})], [2], 1
    results = [
        measure(env_id, kwargs, pop_size, args.workers, args.rounds) for env_id, kwargs in cases for pop_size in args.pop_sizes
    ]
    command = "python benchmarks/ray_rollouts.py " + " ".join(argv if argv is not None else sys.argv[1:])
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ray_rollouts.json").write_text(json.dumps({"command": command.strip(), "results": results}, indent=2))
    (args.out / "ray_rollouts.md").write_text(markdown(results, command.strip()))
    print(markdown(results, command.strip()))
    return results


if __name__ == "__main__":
    main()
