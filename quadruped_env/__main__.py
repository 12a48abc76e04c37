"""
``python -m quadruped_env``: a short rollout of the quadruped on flat and on rough terrain, printed.

Two open-loop policies per terrain: standing still (zero joint targets) and a sinusoidal trot. The printout
shows what the environment measures (return, distance, speed, falls, energy, cost of transport).
"""

import argparse

import gymnasium as gym
import numpy as np

import quadruped_env  # noqa: F401  (registers the ids)
from quadruped_env.gaits import open_loop_trot


def run_episode(env_id: str, policy_name: str, steps: int, seed: int) -> dict:
    """
    :param env_id: a registered quadruped id
    :param policy_name: "stand" or "trot"
    :param steps: at most this many control steps
    :param seed: reset seed (the rough terrain is drawn from it)
    :return: the episode's return, length and terrain-invariant metrics
    """
    env = gym.make(env_id)
    env.reset(seed=seed)
    dt = env.unwrapped.dt
    episode_return, info = 0.0, {}
    for k in range(steps):
        action = np.zeros(8) if policy_name == "stand" else open_loop_trot(k * dt)
        _, reward, terminated, truncated, info = env.step(action)
        episode_return += reward
        if terminated or truncated:
            break
    length = k + 1
    distance = info["x_distance"]
    weight = env.unwrapped.total_mass * 9.81
    return {
        "env": env_id,
        "policy": policy_name,
        "return": episode_return,
        "steps": length,
        "distance": distance,
        "speed": distance / (length * dt),
        "fell": info["fell"],
        "energy": info["energy"],
        "cost_of_transport": info["energy"] / (weight * distance) if distance > 1e-3 else float("inf"),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m quadruped_env", description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=500, help="control steps per rollout (50 per second)")
    parser.add_argument("--seed", type=int, default=0, help="reset seed")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps={args.steps} must be >= 1")
    header = f"{'env':<18} {'policy':<6} {'return':>9} {'steps':>5} {'dist m':>7} {'m/s':>6} {'fell':>5} {'J':>7} {'CoT':>6}"
    print(header)
    print("-" * len(header))
    for env_id in ("QuadrupedFlat-v0", "QuadrupedRough-v0"):
        for policy_name in ("stand", "trot"):
            r = run_episode(env_id, policy_name, args.steps, args.seed)
            print(
                f"{r['env']:<18} {r['policy']:<6} {r['return']:9.1f} {r['steps']:5d} {r['distance']:7.2f} {r['speed']:6.2f}"
                f" {r['fell']!s:>5} {r['energy']:7.1f} {r['cost_of_transport']:6.2f}"
            )


if __name__ == "__main__":
    main()
