"""
fitness_horizon (sb3_cem.horizon_fitness): in the gradient generations each scored rollout stops after H env steps
and its fitness is its discounted return plus the critic's discounted value of the state it reached; the learner's
exploration stays whole episodes; the best individual is kept among the estimates; bad values are refused.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from tiny_cem import (
    EPISODE_STEPS,
    POP_SIZE,
    EvaluatedPopulations,
    actor_from,
    env_action,
    fixed_reset_pendulum,
    make_model,
    one_torch_thread,  # noqa: F401  (autouse fixture)
    replayed_return,
)

from sb3_cem import CEMDDPG, CEMTD3

HORIZON = 7


def told_fitness(model) -> list[np.ndarray]:
    told = []
    tell = model.cem.tell
    model.cem.tell = lambda population, fitness: told.append(np.array(fitness)) or tell(population, fitness)
    return told


def horizon_fitness_by_hand(model, parameters: np.ndarray, horizon: int) -> float:
    """Replay ``horizon`` steps from the fixed reset; discounted rewards plus gamma^H min Q(s_H, pi(s_H))."""
    actor = actor_from(model, parameters)
    env = fixed_reset_pendulum()
    observation, _ = env.reset()
    total = 0.0
    for step in range(horizon):
        observation, reward, terminated, truncated, _ = env.step(env_action(actor, observation[None], env.action_space)[0])
        total += model.gamma**step * float(reward)
        if terminated or truncated:
            return total
    with th.no_grad():
        state = th.as_tensor(observation[None], dtype=th.float32)
        q_values = model.critic(state, actor(state))
    return total + model.gamma**horizon * float(th.cat(q_values, dim=1).min())


@pytest.mark.parametrize("algo", [CEMTD3, CEMDDPG])
def test_a_gradient_generations_fitness_is_the_discounted_h_step_return_plus_the_critics_value(algo):
    model = make_model(algo, env=fixed_reset_pendulum(), fitness_horizon=HORIZON)
    evaluated, told = EvaluatedPopulations(model), told_fitness(model)
    model.learn(1)  # up to learning_starts (40 steps): whole episodes, undiscounted returns
    model.learn(1, reset_num_timesteps=False)  # the first gradient generation: the critic is trained before it
    assert model._n_critic_updates > 0 and len(told) == 2
    assert model.num_timesteps == POP_SIZE * EPISODE_STEPS + POP_SIZE * HORIZON
    # the critic is not trained during the rollouts (block updates): as it is now, it scored the last generation
    population = evaluated.populations[-1]  # improved individuals included, as they were evaluated
    expected = [horizon_fitness_by_hand(model, individual, HORIZON) for individual in population]
    np.testing.assert_allclose(told[-1], expected, rtol=1e-5, atol=1e-4)
    # each cut rollout is stored as unfinished, and the next individual starts from a fresh episode
    start = fixed_reset_pendulum().reset()[0]
    first_row = POP_SIZE * EPISODE_STEPS
    rows = slice(first_row, first_row + POP_SIZE * HORIZON)
    assert not model.replay_buffer.dones[rows].any()
    for individual in range(POP_SIZE):
        np.testing.assert_allclose(model.replay_buffer.observations[first_row + individual * HORIZON, 0], start, rtol=1e-6)


def test_under_vec_normalize_the_critics_value_is_taken_back_to_the_envs_reward_scale():
    env = VecNormalize(DummyVecEnv([fixed_reset_pendulum]), gamma=0.99)
    model = make_model(CEMTD3, env=env, fitness_horizon=HORIZON)
    model.learn(1)
    model.learn(1, reset_num_timesteps=False)
    scale = np.sqrt(env.ret_rms.var + env.epsilon)
    assert scale > 2  # Pendulum's returns: a scale far from 1, so that a missing conversion shows
    action = np.array([0.3], dtype=np.float32)
    with th.no_grad():
        state = th.as_tensor(model._last_obs, dtype=th.float32)
        q_value = float(th.cat(model.critic(state, th.as_tensor(action[None])), dim=1).min())
    assert model._cut_rollout_value(0, action) == pytest.approx(q_value * scale, rel=1e-6)


def test_a_rollout_that_ends_before_its_horizon_is_its_discounted_return_without_the_critic():
    horizon = EPISODE_STEPS + 5  # the 20-step episodes end first
    model = make_model(CEMTD3, env=fixed_reset_pendulum(), fitness_horizon=horizon)
    evaluated, told = EvaluatedPopulations(model), told_fitness(model)
    for _ in range(3):
        model.learn(1, reset_num_timesteps=False)
    assert model._n_critic_updates > 0
    expected = [horizon_fitness_by_hand(model, individual, horizon) for individual in evaluated.populations[-1]]
    np.testing.assert_allclose(told[-1], expected, rtol=1e-5)
    assert model.num_timesteps == 3 * POP_SIZE * EPISODE_STEPS


def test_the_learners_exploration_episodes_stay_whole():
    model = make_model(
        CEMTD3, env=fixed_reset_pendulum(), fitness_horizon=HORIZON, rl_learner=True, n_grad=1, learner_episodes=1
    )
    for _ in range(2):
        model.learn(1, reset_num_timesteps=False)
    # the gradient generation: the population (its last member the learner) cut at H, then one whole episode
    assert model.num_timesteps == POP_SIZE * EPISODE_STEPS + POP_SIZE * HORIZON + EPISODE_STEPS


def test_the_best_individual_is_kept_among_the_estimates():
    # rewards shifted up: a whole 20-step episode's return is larger than any 7-step estimate with an early critic
    env = gym.wrappers.TransformReward(fixed_reset_pendulum(), lambda reward: reward + 10.0)
    model = make_model(CEMTD3, env=env, fitness_horizon=HORIZON)
    evaluated, told = EvaluatedPopulations(model), told_fitness(model)
    model.learn(1)
    assert not model.best_fitness_is_estimate and model.best_fitness == told[0].max()
    for _ in range(3):
        model.learn(1, reset_num_timesteps=False)
    estimates = np.concatenate(told[1:])  # the gradient generations' fitness only
    assert told[0].min() > estimates.max()
    assert model.best_fitness_is_estimate and model.best_fitness == estimates.max()
    best = int(np.argmax(estimates))
    np.testing.assert_array_equal(model.best_individual, np.concatenate(evaluated.populations[1:])[best])


def test_the_reference_scores_whole_episodes():
    model = make_model(CEMTD3, env=fixed_reset_pendulum())
    for _ in range(3):
        model.learn(1, reset_num_timesteps=False)
    assert model.num_timesteps == 3 * POP_SIZE * EPISODE_STEPS and model.fitness_horizon is None


def test_the_horizon_is_saved_and_loaded(tmp_path):
    model = make_model(CEMTD3, env=fixed_reset_pendulum(), fitness_horizon=HORIZON)
    model.save(tmp_path / "model.zip")
    assert CEMTD3.load(tmp_path / "model.zip", env=fixed_reset_pendulum()).fitness_horizon == HORIZON


@pytest.mark.parametrize("value", [0, -3, 2.5, True, "7"])
def test_a_horizon_that_is_not_a_positive_integer_is_refused(value):
    with pytest.raises(ValueError, match=rf"fitness_horizon must be None or an integer >= 1, got {value!r}"):
        make_model(CEMTD3, fitness_horizon=value)


def test_a_horizon_on_several_envs_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"fitness_horizon needs a single env .* got 2 envs"):
        make_model(CEMTD3, env=make_vec_env(fixed_reset_pendulum, n_envs=2), fitness_horizon=HORIZON)
    make_model(CEMTD3, env=fixed_reset_pendulum(), fitness_horizon=HORIZON).save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match="got 3 envs"):
        CEMTD3.load(tmp_path / "model.zip", env=make_vec_env(fixed_reset_pendulum, n_envs=3))


def test_a_horizon_with_ray_rollout_workers_is_refused():
    with pytest.raises(ValueError, match="fitness_horizon needs in-process rollouts"):
        make_model(CEMTD3, fitness_horizon=HORIZON, rollout_workers=2)


def test_plain_cem_scores_whole_episodes_with_a_fitness_horizon_as_it_has_no_trained_critic():
    model = make_model(CEMTD3, env=fixed_reset_pendulum(), n_grad=0, fitness_horizon=HORIZON)
    evaluated, told = EvaluatedPopulations(model), told_fitness(model)
    model.learn(3 * POP_SIZE * EPISODE_STEPS)
    assert len(told) == 3 and model.num_timesteps == 3 * POP_SIZE * EPISODE_STEPS  # no rollout cut at H steps
    assert model._n_critic_updates == 0
    for population, fitness in zip(evaluated.populations, told, strict=True):
        np.testing.assert_allclose(fitness, [replayed_return(model, individual) for individual in population], rtol=1e-5)
