"""
The population's rollouts at their edges: rollout noise is drawn per action component and clipped to the box, the
mean actor that fills an idle env of a parallel rollout acts without noise, and under VecNormalize the replay
buffer holds the env's own observations and rewards, from which fitness is scored. Written to kill the mutants
that benchmarks/mutation.py found alive (benchmarks/results/mutation/summary.md).
"""

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from tiny_cem import GENERATION_STEPS, fixed_reset_pendulum, make_model, one_torch_thread  # noqa: F401

import quadruped_env
from sb3_cem import CEMTD3


def actions_of(model, parameters, observations) -> np.ndarray:
    """:return: the deterministic actions (policy scale) of an actor with these flat parameters"""
    actor = model.policy.make_actor()
    model._set_actor_parameters(actor, parameters)
    with th.no_grad():
        return actor(th.as_tensor(observations, dtype=th.float32)).numpy()


def spy_on_populations(model) -> list[np.ndarray]:
    populations = []
    original = model._evaluate_population

    def spy(population, callback, noise=None):
        populations.append(population.copy())
        return original(population, callback, noise)

    model._evaluate_population = spy
    return populations


def test_rollout_noise_is_drawn_per_action_component_and_clipped_to_the_box():
    env = quadruped_env.QuadrupedEnv(episode_length=20)  # 8 action components
    model = make_model(CEMTD3, env=env, pop_size=2, n_grad=0, learning_starts=10_000, rollout_noise=1.0)
    populations = spy_on_populations(model)
    model.learn(1)
    assert model.num_timesteps == 40
    stored = model.replay_buffer.actions[:40, 0]
    clean = np.concatenate(
        [actions_of(model, populations[0][i], model.replay_buffer.observations[20 * i : 20 * (i + 1), 0]) for i in (0, 1)]
    )
    assert stored.min() == -1.0 and stored.max() == 1.0  # clipped at both ends of the policy's box
    noise = (stored - clean)[np.abs(stored) < 1.0]
    assert 0.4 < np.std(noise) < 1.0  # a std of 1, truncated by the clipping
    inside = np.abs(stored) < 1.0
    rows = [row for row in range(40) if inside[row].sum() >= 2]
    assert len(rows) > 10
    for row in rows:  # one draw per component, not one per step
        assert np.ptp((stored - clean)[row][inside[row]]) > 0


def test_on_parallel_envs_the_mean_actor_filling_an_idle_env_acts_without_noise():
    env = DummyVecEnv([lambda steps=steps: Monitor(gym.make("Pendulum-v1", max_episode_steps=steps)) for steps in (20, 25)])
    model = CEMTD3("MlpPolicy", env, seed=0, pop_size=4, n_grad=2, learning_starts=40, rollout_noise=0.5,
                   policy_kwargs=dict(net_arch=[16, 16]))  # fmt: skip
    mean_actor = model._get_actor_parameters(model.actor)
    model.learn(1)
    # env 0 scores individuals 0 and 2 (steps 0-39), then runs the mean actor while env 1 finishes (steps 40-49)
    assert model.num_timesteps == 2 * 50
    stored = model.replay_buffer.actions[40:50, 0]
    np.testing.assert_allclose(stored, actions_of(model, mean_actor, model.replay_buffer.observations[40:50, 0]), atol=1e-6)


def test_under_vec_normalize_the_buffer_holds_the_envs_own_observations_and_fitness_its_own_rewards():
    env = VecNormalize(DummyVecEnv([fixed_reset_pendulum]), gamma=0.99)
    model = make_model(CEMTD3, env=env, learning_starts=10_000)
    told = []
    tell = model.cem.tell
    model.cem.tell = lambda population, fitness: told.append(np.array(fitness)) or tell(population, fitness)
    model.learn(1)
    first_observation, _ = fixed_reset_pendulum().reset()
    np.testing.assert_allclose(model.replay_buffer.observations[0, 0], first_observation, rtol=1e-6)
    rewards = model.replay_buffer.rewards[:GENERATION_STEPS, 0].reshape(4, 20).sum(axis=1)
    np.testing.assert_allclose(told[0], rewards, rtol=1e-5)


def test_episodes_as_long_as_the_episode_step_limit_are_scored_not_refused():
    model = make_model(CEMTD3, episode_step_limit=20, learning_starts=10_000)  # the episodes are 20 steps long
    model.learn(1)
    assert model.cem.generation == 1 and model.num_timesteps == GENERATION_STEPS
