"""
Learning quality of CEMTD3's fast path against its reference path, at a fixed budget, several seeds.

Each run trains CEMTD3 with one of the paths below for ``--steps`` env steps and scores the CEM mean actor
(what CEM-RL reports) over ``--eval-episodes`` episodes of a separately seeded env. The fast path passes
when its mean final return lies within the seed spread (min to max over seeds) of the sequential fp32 path;
"not below" reports the one-sided test (mean at least the reference's worst seed).

    sequential_fp32   gradient_schedule="sequential" (the reference's), float32
    batched_fp32      gradient_schedule="batched", float32
    batched_bf16      gradient_schedule="batched", update_dtype="bfloat16"
    sequential_medium gradient_schedule="sequential", matmul_precision="medium" (oneDNN's bf16 matmuls)
    batched_medium    gradient_schedule="batched", matmul_precision="medium"

Resumable: every finished run is written at once to ``<out>/fast_path_quality.json``; a run already there
is not trained again, so an interrupted invocation continues where it stopped.

    python benchmarks/fast_path_quality.py                       # writes benchmarks/results/fast_path_quality.*
    python benchmarks/fast_path_quality.py --smoke --out /tmp/q  # seconds, for the tests
    python benchmarks/fast_path_quality.py --net-arch 400 300 --out benchmarks/results/fast_path_quality_400_300

A results file holds runs of one set of budgets: resuming it with other budgets (``--net-arch``, ``--smoke``)
is refused, exit status 2.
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
import numpy as np
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import quadruped_env  # noqa: F401  (registers the ids)
from sb3_cem import CEMTD3

PATHS = {
    "sequential_fp32": {"gradient_schedule": "sequential"},
    "batched_fp32": {"gradient_schedule": "batched"},
    "batched_bf16": {"gradient_schedule": "batched", "update_dtype": "bfloat16"},
    "sequential_medium": {"gradient_schedule": "sequential", "matmul_precision": "medium"},
    "batched_medium": {"gradient_schedule": "batched", "matmul_precision": "medium"},
}
REFERENCE_PATH = "sequential_fp32"
# Per env: CEMTD3 settings and the step budget, small enough for a 2-core machine (minutes per run).
# Pendulum: the learning test's settings (tests/test_cem_learning.py). Quadruped: 200-step episodes. 64-64
# networks by default (a few minutes per run); --net-arch 400 300 compares at the benchmarks' networks.
ENVS: dict[str, dict[str, Any]] = {
    "Pendulum-v1": {
        "make": {},
        "model": dict(pop_size=6, n_grad=3, learning_starts=1_000, policy_kwargs=dict(net_arch=[64, 64])),
        "steps": 9_000,
    },
    "QuadrupedFlat-v0": {
        "make": {"episode_length": 200},
        "model": dict(pop_size=6, n_grad=3, learning_starts=2_000, policy_kwargs=dict(net_arch=[64, 64])),
        "steps": 12_000,
    },
}


def run_key(env_id: str, path: str, seed: int) -> str:
    """:return: the name of one run in the results file"""
    return f"{env_id}/{path}/seed{seed}"


def train_and_score(env_id: str, path: str, seed: int, steps: int, eval_episodes: int) -> dict[str, Any]:
    """
    :param env_id: key of :data:`ENVS`
    :param path: key of :data:`PATHS`
    :param seed: the model's seed
    :param steps: env steps to train for
    :param eval_episodes: episodes the final CEM mean actor is scored on
    :return: the run's final return (mean over episodes), its std, the steps taken and the wall time
    """
    config = ENVS[env_id]
    start = time.perf_counter()
    model = CEMTD3("MlpPolicy", gym.make(env_id, **config["make"]), seed=seed, **config["model"], **PATHS[path])
    model.learn(steps)
    seconds = time.perf_counter() - start
    eval_env = Monitor(gym.make(env_id, **config["make"]))
    eval_env.reset(seed=10_000 + seed)
    returns, _ = evaluate_policy(
        model, eval_env, n_eval_episodes=eval_episodes, deterministic=True, return_episode_rewards=True
    )
    return {
        "env": env_id,
        "path": path,
        "seed": seed,
        "final_return": float(np.mean(returns)),
        "final_return_std": float(np.std(returns)),
        "env_steps": model.num_timesteps,
        "train_seconds": seconds,
    }


def summarise(runs: dict[str, dict[str, Any]], env_ids: list[str], paths: list[str]) -> dict[str, Any]:
    """
    :param runs: finished runs by :func:`run_key`
    :param env_ids: envs compared
    :param paths: paths compared
    :return: per env and path: mean, std, min and max of the final returns over seeds, mean training time,
        and for each fast path whether its mean lies within the reference path's seed spread
    """
    summary: dict[str, Any] = {}
    for env_id in env_ids:
        summary[env_id] = {}
        for path in paths:
            done = [run for run in runs.values() if run["env"] == env_id and run["path"] == path]
            if not done:
                continue
            finals = [run["final_return"] for run in done]
            summary[env_id][path] = {
                "seeds": sorted(run["seed"] for run in done),
                "mean": statistics.mean(finals),
                "std": statistics.pstdev(finals),
                "min": min(finals),
                "max": max(finals),
                "train_seconds_mean": statistics.mean(run["train_seconds"] for run in done),
            }
        reference = summary[env_id].get(REFERENCE_PATH)
        for path, stats in summary[env_id].items():
            if reference is not None and path != REFERENCE_PATH:
                stats["within_reference_seed_spread"] = reference["min"] <= stats["mean"] <= reference["max"]
                stats["not_below_reference_seed_spread"] = stats["mean"] >= reference["min"]
                stats["speedup_vs_reference"] = reference["train_seconds_mean"] / stats["train_seconds_mean"]
    return summary


def yes_no(value: bool | None) -> str:
    """:return: "yes", "NO", or "" for a comparison not made (the reference path itself)"""
    return "" if value is None else ("yes" if value else "NO")


def write_report(result: dict[str, Any], out: Path) -> None:
    """
    :param result: runs, summary and settings
    :param out: folder for fast_path_quality.json and fast_path_quality.txt
    """
    out.mkdir(parents=True, exist_ok=True)
    target = out / "fast_path_quality.json"
    temporary = target.with_suffix(".json.tmp")
    temporary.write_text(json.dumps(result, indent=2) + "\n")
    os.replace(temporary, target)  # a crash never leaves a half-written results file
    lines = [f"# {result['command']}", f"# {result['machine']}, {result['torch_threads']} torch threads"]
    lines.append(
        f"{'env':<17} {'path':<18} {'seeds':<8} {'mean':>9} {'std':>8} {'min':>9} {'max':>9} {'train s':>8}"
        f" {'speedup':>8} {'in spread':>9} {'not below':>9}"
    )
    for env_id, paths in result["summary"].items():
        for path, s in paths.items():
            within = s.get("within_reference_seed_spread")
            not_below = s.get("not_below_reference_seed_spread")
            lines.append(
                f"{env_id:<17} {path:<18} {','.join(map(str, s['seeds'])):<8} {s['mean']:9.1f} {s['std']:8.1f}"
                f" {s['min']:9.1f} {s['max']:9.1f} {s['train_seconds_mean']:8.1f}"
                f" {s.get('speedup_vs_reference', 1.0):8.2f} {yes_no(within):>9} {yes_no(not_below):>9}"
            )
    (out / "fast_path_quality.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=list(ENVS), choices=list(ENVS), help="envs to compare on")
    parser.add_argument("--paths", nargs="+", default=list(PATHS), choices=list(PATHS), help="paths to compare")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="seeds of every env and path")
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes scoring the final mean actor")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument(
        "--net-arch", type=int, nargs="+", help="hidden layers of actor and critic for every env (default: 64 64)"
    )
    parser.add_argument("--smoke", action="store_true", help="tiny budgets for the test suite")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results", help="folder for the results")
    args = parser.parse_args(argv)
    for name in ("eval_episodes", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')}={getattr(args, name)} must be >= 1")
    if args.net_arch is not None and min(args.net_arch) < 1:
        parser.error(f"--net-arch={' '.join(map(str, args.net_arch))} must be positive layer widths")
    return args


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    th.set_num_threads(args.threads)
    if args.smoke:
        # A few generations with gradient steps on 20-step episodes: seconds, not a quality measurement.
        for config in ENVS.values():
            config["make"] = {"max_episode_steps": 20} if not config["make"] else {"episode_length": 20}
            config["model"] = {**config["model"], "learning_starts": 100, "policy_kwargs": dict(net_arch=[16, 16])}
            config["steps"] = 360
        args.seeds, args.eval_episodes = args.seeds[:1], 2
    if args.net_arch is not None:
        for config in ENVS.values():
            config["model"] = {**config["model"], "policy_kwargs": dict(net_arch=list(args.net_arch))}
    budgets = {env_id: {"steps": config["steps"], **config["model"], **config["make"]} for env_id, config in ENVS.items()}
    # Round-trip through JSON so that tuples and lists compare equal with what a results file holds.
    budgets = json.loads(json.dumps(budgets))
    results_file = args.out / "fast_path_quality.json"
    runs: dict[str, dict[str, Any]] = {}
    if results_file.exists():
        previous = json.loads(results_file.read_text())
        if previous.get("budgets", budgets) != budgets:
            message = f"{results_file} holds runs with budgets {previous['budgets']}, not {budgets}; choose another --out"
            print(f"fast_path_quality.py: error: {message}", file=sys.stderr)
            raise SystemExit(2)
        runs = previous["runs"]
    result: dict[str, Any] = {
        "command": " ".join(["python", "benchmarks/fast_path_quality.py", *(argv if argv is not None else sys.argv[1:])]),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {th.__version__}",
        "torch_threads": args.threads,
        "budgets": budgets,
        "runs": runs,
        "trained_now": [],
    }
    for seed in args.seeds:  # seed-major: an interrupted invocation leaves whole seeds, all paths compared
        for env_id in args.envs:
            for path in args.paths:
                key = run_key(env_id, path, seed)
                if key in runs:
                    continue
                runs[key] = train_and_score(env_id, path, seed, ENVS[env_id]["steps"], args.eval_episodes)
                result["trained_now"].append(key)
                result["summary"] = summarise(
                    runs, compared(runs, "env", list(ENVS), args.envs), compared(runs, "path", list(PATHS), args.paths)
                )
                write_report(result, args.out)
    result["summary"] = summarise(
        runs, compared(runs, "env", list(ENVS), args.envs), compared(runs, "path", list(PATHS), args.paths)
    )
    write_report(result, args.out)
    return result


def compared(runs: dict[str, dict[str, Any]], field: str, order: list[str], asked: list[str]) -> list[str]:
    """
    :param runs: finished runs
    :param field: "env" or "path"
    :param order: all known values of the field, in report order
    :param asked: the values asked for on this command line
    :return: the values to report: those asked for and those of earlier runs in the results file
    """
    present = set(asked) | {run[field] for run in runs.values()}
    return [value for value in order if value in present]


if __name__ == "__main__":
    main()
