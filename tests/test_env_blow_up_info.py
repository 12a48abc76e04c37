"""
A physics blow-up ends the episode with the same ``info`` as any step, so that evaluation reads the episode's
distance and energy, and a zero reward, from its last step. Written to kill the mutants that
benchmarks/mutation.py found alive (benchmarks/results/mutation/summary.md).
"""

import numpy as np
import pytest

import quadruped_env
from quadruped_env.gaits import open_loop_trot
from quadruped_env.reward import REWARD_TERMS


def blow_up(env) -> None:
    """Give the robot absurd velocities: MuJoCo's next step diverges."""
    qvel = env.data.qvel.copy()
    qvel[:] = 1e30
    env.set_state(env.data.qpos.copy(), qvel)


def test_a_blow_up_step_reports_the_episodes_distance_and_energy_so_far_and_no_reward():
    env = quadruped_env.QuadrupedEnv()
    env.reset(seed=0)
    for k in range(40):
        _, _, terminated, _, walked = env.step(open_loop_trot(k * 0.02))
        assert not terminated
    assert walked["x_distance"] > 0.01 and walked["energy"] > 0.1
    blow_up(env)
    _, reward, terminated, truncated, info = env.step(np.zeros(8))
    assert info["physics_diverged"] and terminated and not truncated
    assert reward == 0.0 and {name: info[name] for name in REWARD_TERMS} == dict.fromkeys(REWARD_TERMS, 0.0)
    assert info["x_distance"] == walked["x_distance"]  # the distance walked before the blow-up, not reset
    assert info["energy"] == walked["energy"]  # nothing more was spent
    assert info["forward_velocity"] == 0.0 and info["fell"] is False


@pytest.mark.parametrize("episode_length", [3, 50])
def test_a_blow_up_on_the_last_step_is_truncated_too(episode_length):
    env = quadruped_env.QuadrupedEnv(episode_length=episode_length)
    env.reset(seed=0)
    env.step(np.zeros(8))
    env.step(np.zeros(8))
    blow_up(env)
    *_, terminated, truncated, info = env.step(np.zeros(8))
    assert info["physics_diverged"] and terminated
    assert truncated == (episode_length == 3)
