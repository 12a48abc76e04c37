"""
Environment speed, in one run: env.step per second of QuadrupedFlat-v0, QuadrupedRough-v0 and Gymnasium's Ant-v5,
and raw mj_step per second of our model, measured in interleaved rounds (A B C A B C ...) so that machine drift
cancels; medians over the rounds.

The quadruped envs are stepped with the open-loop trot of quadruped_env.gaits (realistic contacts), Ant-v5 with a fixed
sequence of random actions. Raw physics replays the same controls on a bare ``MjData`` with
``mj_step(nstep=frame_skip)``, so ``env.step / (frame_skip * mj_step)`` is the env's cost over its physics.

    python benchmarks/env_throughput.py                # full run, writes benchmarks/results/env_throughput.{txt,json}
    python benchmarks/env_throughput.py --smoke --out /tmp/x   # a few hundred steps, for the tests
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

import quadruped_env  # noqa: F401  (registers the ids)
from quadruped_env.gaits import open_loop_trot


def time_env_steps(env: gym.Env, actions: np.ndarray) -> float:
    """:return: env.step calls per second over ``actions``, resetting when an episode ends"""
    env.reset(seed=0)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - start)


def time_raw_physics(env: gym.Env, actions: np.ndarray) -> float:
    """
    :return: mj_step calls per second along the very trajectory that ``time_env_steps`` takes: the env runs as
        usual, and only its ``mj_step(nstep=frame_skip)`` calls are timed
    """
    unwrapped = env.unwrapped
    model, data, frame_skip = unwrapped.model, unwrapped.data, unwrapped.frame_skip
    physics_seconds = 0.0

    def timed_simulation(ctrl: np.ndarray, n_frames: int) -> None:
        nonlocal physics_seconds
        data.ctrl[:] = ctrl
        start = time.perf_counter()
        mujoco.mj_step(model, data, nstep=n_frames)
        physics_seconds += time.perf_counter() - start
        mujoco.mj_rnePostConstraint(model, data)

    unwrapped._step_mujoco_simulation = timed_simulation
    try:
        time_env_steps(env, actions)
    finally:
        del unwrapped._step_mujoco_simulation
    return len(actions) * frame_skip / physics_seconds


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=5000, help="env steps per measurement")
    parser.add_argument("--rounds", type=int, default=7, help="interleaved rounds; medians are reported")
    parser.add_argument("--smoke", action="store_true", help="tiny run for the test suite")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results", help="folder for the results")
    args = parser.parse_args(argv)
    if args.smoke:
        args.steps, args.rounds = 200, 2

    envs = {name: gym.make(name) for name in ("QuadrupedFlat-v0", "QuadrupedRough-v0", "Ant-v5")}
    dt = envs["QuadrupedFlat-v0"].unwrapped.dt
    quadruped_actions = open_loop_trot(dt * np.arange(args.steps))
    ant_actions = np.random.default_rng(0).uniform(-1, 1, size=(args.steps, 8))
    samples: dict[str, list[float]] = {key: [] for key in (*envs, "mj_step QuadrupedFlat", "mj_step QuadrupedRough")}
    for _ in range(args.rounds):
        for name, env in envs.items():
            samples[name].append(time_env_steps(env, ant_actions if name == "Ant-v5" else quadruped_actions))
        samples["mj_step QuadrupedFlat"].append(time_raw_physics(envs["QuadrupedFlat-v0"], quadruped_actions))
        samples["mj_step QuadrupedRough"].append(time_raw_physics(envs["QuadrupedRough-v0"], quadruped_actions))

    medians = {key: statistics.median(values) for key, values in samples.items()}
    frame_skip = envs["QuadrupedFlat-v0"].unwrapped.frame_skip
    result = {
        "command": " ".join(["python", "benchmarks/env_throughput.py", *(argv if argv is not None else sys.argv[1:])]),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}",
        "mujoco": mujoco.__version__,
        "steps_per_measurement": args.steps,
        "rounds": args.rounds,
        "median_per_second": medians,
        "flat_over_ant": medians["QuadrupedFlat-v0"] / medians["Ant-v5"],
        "flat_step_over_physics": medians["mj_step QuadrupedFlat"] / (frame_skip * medians["QuadrupedFlat-v0"]),
        "rough_step_over_physics": medians["mj_step QuadrupedRough"] / (frame_skip * medians["QuadrupedRough-v0"]),
    }
    lines = [
        f"# {result['command']}",
        f"# {result['machine']}, mujoco {result['mujoco']}, {args.rounds} interleaved rounds x {args.steps} steps",
        *(f"{key:>24}: {value:10.0f} /s" for key, value in medians.items()),
        f"QuadrupedFlat / Ant-v5 env.step ratio: {result['flat_over_ant']:.2f} (target >= 1.0)",
        f"QuadrupedFlat env.step / ({frame_skip} x mj_step): {result['flat_step_over_physics']:.2f} (target <= 1.5)",
        f"QuadrupedRough env.step / ({frame_skip} x mj_step): {result['rough_step_over_physics']:.2f}",
    ]
    print("\n".join(lines))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "env_throughput.txt").write_text("\n".join(lines) + "\n")
    (args.out / "env_throughput.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
