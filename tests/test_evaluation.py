"""The paper's evaluation protocol: episode metrics, summaries, retention, tables, JSON."""

import json
import math

import numpy as np
import pytest

from sb3_cem.evaluation import (
    GRAVITY,
    EpisodeRecord,
    json_ready,
    metrics_table,
    plot_sweep,
    retention,
    reward_table,
    run_episode,
    summarize,
)


class ScriptedVecEnv:
    """A one-env VecEnv stand-in that replays given (reward, info) steps and then ends the episode."""

    def __init__(self, steps: list[tuple[float, dict]], total_mass: float | None = 10.0) -> None:
        self.steps = steps
        self.mass = total_mass
        self.seeds: list[int] = []

    def seed(self, seed: int) -> None:
        self.seeds.append(seed)

    def reset(self) -> np.ndarray:
        self.t = 0
        return np.zeros((1, 2))

    def step(self, action):
        reward, info = self.steps[self.t]
        self.t += 1
        return np.zeros((1, 2)), np.array([reward]), np.array([self.t == len(self.steps)]), [info]

    def get_attr(self, name: str) -> list:
        if self.mass is None:
            raise AttributeError(name)
        return [self.mass]


class ZeroAgent:
    def predict(self, obs, deterministic: bool = True):
        return np.zeros((1, 1)), None


def quadruped_info(x: float, v: float, fell: bool, energy: float) -> dict:
    return {"x_distance": x, "forward_velocity": v, "fell": fell, "energy": energy}


def test_an_episode_records_distance_speed_falls_and_cost_of_transport_from_info():
    env = ScriptedVecEnv([(1.0, quadruped_info(0.5, 1.0, False, 20.0)), (2.0, quadruped_info(1.0, 3.0, True, 49.05))])
    record = run_episode(ZeroAgent(), env, seed=7)
    assert env.seeds == [7]
    assert record.reward == 3.0 and record.length == 2
    assert record.distance == 1.0  # the last step's x_distance, not a sum
    assert record.forward_speed == 2.0  # mean over steps
    assert record.fell  # fell at some step
    assert record.energy == 49.05  # cumulative in info: the last value
    assert record.cost_of_transport == pytest.approx(49.05 / (10.0 * GRAVITY * 1.0))


def test_cost_of_transport_is_undefined_when_the_robot_did_not_move_forward():
    env = ScriptedVecEnv([(1.0, quadruped_info(-0.2, -0.1, False, 5.0))])
    assert math.isnan(run_episode(ZeroAgent(), env, seed=0).cost_of_transport)


def test_an_env_without_the_quadruped_keys_gets_rewards_only():
    record = run_episode(ZeroAgent(), ScriptedVecEnv([(-1.0, {}), (-2.0, {})], total_mass=None), seed=0)
    assert record.reward == -3.0 and not record.fell
    assert math.isnan(record.distance) and math.isnan(record.cost_of_transport)


def records(rewards, distances=None, fell=None) -> list[EpisodeRecord]:
    distances = distances or [math.nan] * len(rewards)
    fell = fell or [False] * len(rewards)
    return [
        EpisodeRecord(seed=i, reward=r, length=10, distance=d, fell=f)
        for i, (r, d, f) in enumerate(zip(rewards, distances, fell, strict=True))
    ]


def test_summary_has_the_paper_statistics():
    summary = summarize(records([1.0, 2.0, 3.0, 10.0]))
    assert summary["reward"] == {
        "mean": 4.0,
        "std": pytest.approx(np.std([1.0, 2.0, 3.0, 10.0])),  # population std, like np.std
        "median": 2.5,
        "best": 10.0,
    }


def test_summary_fall_rate_is_the_share_of_episodes_that_fell():
    summary = summarize(records([1.0] * 4, distances=[1.0, 2.0, 3.0, 4.0], fell=[True, False, False, True]))
    assert summary["metrics"]["fall_rate"] == 0.5
    assert summary["metrics"]["distance_mean"] == 2.5


def test_retention_is_rough_over_flat_and_undefined_for_a_non_positive_flat_mean():
    flat = summarize(records([100.0, 100.0], distances=[4.0, 4.0]))
    rough = summarize(records([50.0, 30.0], distances=[1.0, 2.0]))
    kept = retention({"Flat": flat, "Rough": rough})
    assert kept == {"of": "Rough", "over": "Flat", "reward": 0.4, "distance": 0.375}
    negative = summarize(records([-5.0, -5.0], distances=[-1.0, -1.0]))
    assert math.isnan(retention({"Flat": negative, "Rough": rough})["reward"])
    assert retention({"Flat": flat}) is None


def test_reward_table_has_one_row_per_algorithm_with_four_columns_per_terrain():
    summaries = {"QuadrupedFlat-v0": summarize(records([1.0, 3.0])), "QuadrupedRough-v0": summarize(records([2.0]))}
    header, _, row = reward_table("cem_td3", summaries).splitlines()
    assert header.count("|") - 1 == 1 + 2 * 4
    assert header.startswith("| algorithm | QuadrupedFlat-v0 mean | QuadrupedFlat-v0 std | QuadrupedFlat-v0 median")
    assert row == "| CEM-TD3 | 2.00 | 1.00 | 2.00 | 3.00 | 2.00 | 0.00 | 2.00 | 2.00 |"


def test_metrics_table_says_n_a_for_metrics_the_env_does_not_report():
    table = metrics_table({"Pendulum-v1": summarize(records([1.0]))})
    assert table.splitlines()[-1] == "| Pendulum-v1 | 1 | n/a | n/a | n/a | n/a | 10.0 |"


def test_json_has_no_nan():
    text = json.dumps(json_ready({"a": [math.nan, 1.0], "b": {"c": math.inf}}), allow_nan=False)
    assert json.loads(text) == {"a": [None, 1.0], "b": {"c": None}}


def test_sweep_plot_is_a_png(tmp_path):
    points = [
        {"terrain_amplitude": a, "reward": {"mean": m, "std": 1.0}, "metrics": {"distance_mean": d}}
        for a, m, d in [(0.0, 10.0, 3.0), (0.05, 5.0, 1.0)]
    ]
    plot_sweep(points, "terrain_amplitude", "td3", "QuadrupedRough-v0", tmp_path / "curve.png")
    assert (tmp_path / "curve.png").read_bytes()[:4] == b"\x89PNG"
