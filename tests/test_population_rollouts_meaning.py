"""
The population's rollouts at their edges: rollout noise is drawn per action component and clipped to the box, the
mean actor that fills an idle env of a parallel rollout acts without noise, and under VecNormalize the replay
buffer holds the env's own observations and rewards, from which fitness is scored. Written to kill the mutants
that benchmarks/mutation.py found alive (benchmarks/results/mutation/summary.md).
"""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from tiny_cem import (
    GENERATION_STEPS,
    POP_SIZE,
    EvaluatedPopulations,
    actions_of,
    fixed_reset_pendulum,
    make_model,
    one_torch_thread,  # noqa: F401  (autouse fixture)
)

import quadruped_env
from sb3_cem import CEMTD3


def test_rollout_noise_is_drawn_per_action_component_and_clipped_to_the_box():
    env = quadruped_env.QuadrupedEnv(episode_length=20)  # 8 action components
    model = make_model(CEMTD3, env=env, pop_size=2, n_grad=0, learning_starts=10_000, rollout_noise=1.0)
    populations = EvaluatedPopulations(model).populations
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


@pytest.mark.parametrize("observation_shape", [None, (3, 1)])  # (3, 1): not the batched rollout (1-D only)
def test_on_parallel_envs_the_mean_actor_filling_an_idle_env_acts_without_noise(observation_shape):
    def make(steps):
        env = gym.make("Pendulum-v1", max_episode_steps=steps)
        return Monitor(gym.wrappers.ReshapeObservation(env, observation_shape) if observation_shape else env)

    env = DummyVecEnv([lambda steps=steps: make(steps) for steps in (20, 25)])
    model = CEMTD3("MlpPolicy", env, seed=0, pop_size=4, n_grad=2, learning_starts=40, rollout_noise=0.5,
                   policy_kwargs=dict(net_arch=[16, 16]))  # fmt: skip
    assert (model._rollout_layout is None) == (observation_shape is not None)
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


class SucceedsAtTheEnd(gym.Wrapper):
    """Reports ``is_success`` on every step, True on an episode's last one (as goal-reaching envs do)."""

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        return observation, reward, terminated, truncated, {**info, "is_success": terminated or truncated}


def test_the_populations_episodes_are_counted_in_sb3s_success_buffer():
    model = make_model(CEMTD3, env=SucceedsAtTheEnd(fixed_reset_pendulum()), learning_starts=10_000)
    model.learn(1)  # one generation: 4 individuals, one episode each
    assert list(model.ep_success_buffer) == [True] * 4  # SB3 records success once per finished episode


class RecordsObservations(gym.Wrapper):
    """Keeps every observation it hands out (reset and step), before any VecNormalize above it."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.seen: list[np.ndarray] = []

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        self.seen.append(observation.copy())
        return observation, info

    def step(self, action):
        observation, *rest = self.env.step(action)
        self.seen.append(observation.copy())
        return observation, *rest


def test_after_a_mid_episode_reset_under_vec_normalize_the_buffer_holds_the_envs_own_observations():
    # episodes of 20 and 25 steps on two envs: each generation ends with env 0 mid-episode, so the next one starts
    # with a reset of both envs, whose first stored observations must be the envs' own, not the normalised ones
    recorders = [RecordsObservations(gym.make("Pendulum-v1", max_episode_steps=steps)) for steps in (20, 25)]
    env = VecNormalize(DummyVecEnv([lambda r=r: Monitor(r) for r in recorders]), gamma=0.99)
    model = CEMTD3("MlpPolicy", env, seed=0, pop_size=4, n_grad=2, learning_starts=10_000, policy_kwargs=dict(net_arch=[16]))
    resets = []
    reset_env = model._reset_env
    model._reset_env = lambda: resets.append(model.num_timesteps) or reset_env()
    model.learn(1)
    model.learn(1, reset_num_timesteps=False)
    assert resets == [100]  # the second generation began with a reset
    stored = model.replay_buffer.observations[: model.replay_buffer.pos]
    for env_index, recorder in enumerate(recorders):
        seen = np.stack(recorder.seen)
        for observation in stored[:, env_index]:
            assert np.min(np.abs(seen - observation).max(axis=1)) < 1e-6


def test_saturation_counts_every_action_component_on_parallel_envs():
    env = DummyVecEnv([lambda: quadruped_env.QuadrupedEnv(episode_length=10)] * 2)  # 8 action components
    model = make_model(CEMTD3, env=env, pop_size=2, n_grad=0, learning_starts=10_000)
    mean = model._get_actor_parameters(model.actor)
    n_actions = 8
    last_layer = model.actor.mu[-2]
    n_last = last_layer.weight.numel() + n_actions
    at_the_limits, at_zero = mean.copy(), mean.copy()
    at_the_limits[-n_actions:] = 100.0  # tanh(100 + w . h) = 1 in every component
    at_zero[-n_last:] = 0.0  # no weights, no bias: every action component 0
    results = []
    evaluate = model._evaluate_population

    def evaluate_ours(population, callback, noise=None):
        results.append(evaluate(np.stack([at_the_limits, at_zero]), callback, noise))
        return results[-1]

    model._evaluate_population = evaluate_ours
    model.learn(1)
    np.testing.assert_array_equal(results[0].action_saturation, [1.0, 0.0])


def test_one_envs_observation_is_its_own_row_with_the_batch_dimension_kept():
    # the per-env actors of parallel envs without the batched rollout (Dict observations, or a Box that is not
    # 1-D) each see their own env's row
    from sb3_cem.population import PopulationEvaluation

    batch = th.arange(12.0).reshape(3, 2, 2)
    for index in range(3):
        assert th.equal(PopulationEvaluation._select_env(batch, index), batch[index][None])
    for index in range(3):
        selected = PopulationEvaluation._select_env({"a": batch, "b": batch[:, 0]}, index)
        assert th.equal(selected["a"], batch[index][None]) and th.equal(selected["b"], batch[index, 0][None])


class CountingResets(gym.Wrapper):
    """Counts the env's resets in a shared list (one entry per reset)."""

    def __init__(self, env: gym.Env, resets: list):
        super().__init__(env)
        self.resets = resets

    def reset(self, **kwargs):
        self.resets.append(1)
        return self.env.reset(**kwargs)


@pytest.mark.parametrize(
    "n_envs, kwargs",
    [
        (1, dict(fitness_horizon=7)),  # the gradient generations' rollouts are cut mid-episode, and reset there
        (2, {}),  # both envs end their last episodes together: the vec env has reset them already
    ],
)
def test_every_rollout_starts_from_one_reset_and_a_generation_is_not_reset_again(n_envs, kwargs):
    # A reset costs (the rough terrain draws a new field at each) and draws from the env's generator: a generation
    # that ends with every env at a fresh episode starts the next from there.
    resets: list[int] = []
    env = DummyVecEnv([lambda: CountingResets(fixed_reset_pendulum(), resets) for _ in range(n_envs)])
    model = make_model(CEMTD3, env=env, **kwargs)
    model.learn(1)  # the first generation (before learning_starts): whole episodes
    before, generations = len(resets), model.cem.generation
    model.learn(3 * GENERATION_STEPS, reset_num_timesteps=False)
    later = model.cem.generation - generations
    assert later >= 3 and model._n_critic_updates > 0
    # one reset ends each rollout (an episode's end, or the cut of a fitness horizon), and no other
    assert len(resets) - before == later * POP_SIZE


class ColumnAction(gym.ActionWrapper):
    """Pendulum with a ``(1, 1)`` action Box: each action must reach the env in that shape."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        box = env.action_space
        self.action_space = gym.spaces.Box(box.low.reshape(1, 1), box.high.reshape(1, 1), dtype=box.dtype)

    def action(self, action):
        assert np.shape(action) == (1, 1), f"an action of shape {np.shape(action)} for a (1, 1) action Box"
        return np.reshape(action, (1,))


@pytest.mark.parametrize("observation_shape", [None, (3, 1)])  # (3, 1): not the batched rollout
def test_on_parallel_envs_each_env_receives_actions_in_its_action_boxs_shape(observation_shape):
    def make():
        env = ColumnAction(gym.make("Pendulum-v1", max_episode_steps=20))
        return Monitor(gym.wrappers.ReshapeObservation(env, observation_shape) if observation_shape else env)

    env = DummyVecEnv([make, make])
    model = CEMTD3("MlpPolicy", env, seed=0, pop_size=4, n_grad=2, learning_starts=40,
                   policy_kwargs=dict(net_arch=[16, 16]))  # fmt: skip
    model.learn(1)
    assert model.num_timesteps == 4 * 20
