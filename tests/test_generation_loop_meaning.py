"""
CEMTD3's generation loop where the learner explores beyond the population: its exploration budget is counted in
env steps (episodes x ``n_eval_episodes``), an online learner's exploration acts with its latest weights on one env
and on several (the batched rollout), and a callback that stops training during that exploration stops it at once.
Written to kill the mutants that benchmarks/mutation.py found alive (benchmarks/results/mutation/summary.md).
"""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv
from tiny_cem import (
    EPISODE_STEPS,
    GENERATION_STEPS,
    POP_SIZE,
    EvaluatedPopulations,
    actions_of,
    fixed_reset_pendulum,
    make_model,
    one_torch_thread,  # noqa: F401  (autouse fixture)
)

from sb3_cem import CEMTD3


class StopAfter(BaseCallback):
    def __init__(self, steps: int):
        super().__init__()
        self.stop_at, self.steps = steps, 0

    def _on_step(self) -> bool:
        self.steps += 1
        return self.steps < self.stop_at


def test_the_learners_exploration_budget_counts_every_evaluation_episode():
    # one exploration entry of 2 episodes is 2 x 20 = 40 steps: exactly learner_steps, so no further entry
    model = make_model(
        CEMTD3, rl_learner=True, n_grad=1, n_eval_episodes=2, learner_episodes=1, learner_steps=2 * EPISODE_STEPS
    )
    evaluated = EvaluatedPopulations(model)
    model.learn(1)  # the first generation: no gradient steps, no learner
    # a budget one step past the second generation: the third begins, unless the learner explored on
    model.learn(2 * GENERATION_STEPS + 2 * EPISODE_STEPS + 1, reset_num_timesteps=False)
    assert [len(entries) for entries in evaluated.populations] == [POP_SIZE, POP_SIZE + 1, POP_SIZE + 1]
    assert model.num_timesteps == 3 * (2 * GENERATION_STEPS) + 2 * (2 * EPISODE_STEPS)


@pytest.mark.parametrize("updates", ["generation", "online"])
def test_further_exploration_acts_with_the_learners_weights_as_they_learn(updates):
    model = make_model(CEMTD3, rl_learner=True, n_grad=0, learner_updates=updates, learner_noise=0.0, learner_steps=1)
    evaluated = EvaluatedPopulations(model)
    model.learn(2 * GENERATION_STEPS + EPISODE_STEPS)
    assert [len(entries) for entries in evaluated.populations] == [POP_SIZE, POP_SIZE, 1]
    at_start = evaluated.populations[-1][0]  # the learner when its further exploration episode began
    rows = slice(model.replay_buffer.pos - EPISODE_STEPS, model.replay_buffer.pos)
    stored = model.replay_buffer.actions[rows, 0]
    start_actions = actions_of(model, at_start, model.replay_buffer.observations[rows, 0])
    if updates == "generation":
        np.testing.assert_allclose(stored, start_actions, atol=1e-6)  # it does not learn during the rollouts
    else:
        # the first action is the episode's starting weights'; after it, every step acts with updated weights
        np.testing.assert_allclose(stored[0], start_actions[0], atol=1e-6)
        assert not np.any(np.all(np.isclose(stored[1:], start_actions[1:], atol=1e-4), axis=1))


def test_on_parallel_envs_an_online_learners_exploration_acts_with_its_latest_weights():
    env = make_vec_env(fixed_reset_pendulum, n_envs=2)
    model = make_model(
        CEMTD3, env=env, rl_learner=True, n_grad=0, learner_updates="online", learner_noise=0.0, learner_episodes=2
    )
    assert model._rollout_layout is not None  # the batched rollout: one stacked forward for both envs
    evaluated = EvaluatedPopulations(model)
    model.learn(2 * GENERATION_STEPS)
    entries = evaluated.populations[-1]
    assert len(entries) == POP_SIZE + 2
    snapshot = entries[-1]  # the learner as the generation began
    # the generation's last round: one learner exploration episode on each env
    rows = slice(model.replay_buffer.pos - EPISODE_STEPS, model.replay_buffer.pos)
    for env_index in range(2):
        stored = model.replay_buffer.actions[rows, env_index]
        snapshot_actions = actions_of(model, snapshot, model.replay_buffer.observations[rows, env_index])
        assert not np.any(np.all(np.isclose(stored, snapshot_actions, atol=1e-4), axis=1)), env_index


def test_a_callback_stopping_training_during_the_learners_exploration_stops_the_generation():
    model = make_model(CEMTD3, rl_learner=True, n_grad=1, learner_steps=3 * EPISODE_STEPS, learner_noise=0.3)
    stop_at = 2 * GENERATION_STEPS + EPISODE_STEPS + 5  # within the second further exploration episode
    model.learn(10 * GENERATION_STEPS, callback=StopAfter(stop_at))
    assert model.num_timesteps == stop_at
    assert model.cem.generation == 1  # the interrupted generation is not told to the CEM


class RecordsLiveSteps(BaseCallback):
    """At every env step: who drove each env, its action, its observation and the learner's weights then."""

    def __init__(self):
        super().__init__()
        self.steps: list[tuple[list, np.ndarray, np.ndarray, dict, np.ndarray]] = []

    def _on_step(self) -> bool:
        learner = self.model.learner_actor
        weights = np.concatenate([p.detach().numpy().ravel() for p in learner.parameters()])
        live = dict(self.model._live_entries)
        buffer_actions = self.locals["buffer_actions"].copy()
        self.steps.append((list(self.locals["assignment"]), buffer_actions, self.model._last_obs.copy(), live, weights))
        return True


def test_an_env_idle_before_a_live_one_does_not_keep_that_one_from_its_latest_weights():
    # episodes of 20 and 25 steps: env 0 runs out of entries first and idles while env 1 finishes its learner
    # exploration episode, which must keep acting with the learner's weights as they are updated
    env = DummyVecEnv([lambda steps=steps: Monitor(gym.make("Pendulum-v1", max_episode_steps=steps)) for steps in (20, 25)])
    model = make_model(
        CEMTD3, env=env, rl_learner=True, n_grad=0, learner_updates="online", learner_noise=0.0, learner_episodes=2
    )
    recorder = RecordsLiveSteps()
    model.learn(2 * 2 * GENERATION_STEPS, callback=recorder)
    checked = 0
    for assignment, actions, observation, live, weights in recorder.steps:
        if live and assignment[0] is None and assignment[1] in live:
            expected = actions_of(model, weights, observation[1:2])[0]
            np.testing.assert_allclose(actions[1], expected, atol=1e-6)
            checked += 1
    assert checked >= 5


@pytest.mark.parametrize("updates", ["generation", "online"])
def test_the_learners_fitness_and_losses_are_logged_in_the_gradient_generations_only(monkeypatch, updates):
    from stable_baselines3.common.logger import Logger

    model = make_model(CEMTD3, rl_learner=True, n_grad=1, learner_updates=updates)
    logged, record = [], Logger.record

    def spy(self, key, value, exclude=None):
        logged.append((model.cem.generation, key, value))  # the generation is counted by tell, before the logs
        record(self, key, value, exclude)

    monkeypatch.setattr(Logger, "record", spy)
    model.learn(3 * GENERATION_STEPS)  # generation 1 without gradient steps (learning_starts), 2 and 3 with

    def values(generation, key):
        return [value for g, k, value in logged if g == generation and k == key]

    assert model.cem.generation == 3
    assert values(1, "cem/learner_fitness") == values(1, "train/learner_critic_loss") == []
    for generation in (2, 3):
        (loss,) = values(generation, "train/learner_critic_loss")
        assert np.isfinite(loss) and loss > 0  # the mean of the updates' losses of this generation, none lost
        assert len(values(generation, "cem/learner_fitness")) == 1


@pytest.mark.parametrize("warmup", ["none", "random"])
def test_the_first_generation_without_data_has_neither_gradient_steps_nor_the_learner(monkeypatch, warmup):
    # learning_starts=0: after a random warm-up of 0 steps too, there is nothing to train on yet
    model = make_model(CEMTD3, rl_learner=True, n_grad=1, warmup=warmup, learning_starts=0)
    evaluated, asked, ask = EvaluatedPopulations(model), [], model.cem.ask
    monkeypatch.setattr(model.cem, "ask", lambda: asked.append(ask()) or asked[-1])
    model.learn(1)
    assert model.cem.generation == 1 and model._n_critic_updates == 0
    np.testing.assert_array_equal(evaluated.populations[0], asked[0].astype(np.float32))  # the samples only


def test_a_generation_starting_at_exactly_learning_starts_has_no_gradient_steps_as_in_the_reference():
    # es_grad.py trains once total_steps > start_steps (benchmarks/README: the reference loop)
    model = make_model(CEMTD3, learning_starts=GENERATION_STEPS)
    model.learn(GENERATION_STEPS)
    assert model.num_timesteps == model.learning_starts
    model.learn(GENERATION_STEPS, reset_num_timesteps=False)
    assert model.cem.generation == 2 and model._n_critic_updates == 0
    model.learn(GENERATION_STEPS, reset_num_timesteps=False)
    assert model.cem.generation == 3 and model._n_critic_updates > 0


def test_a_later_individual_of_equal_fitness_does_not_replace_the_best_one_as_argmax_over_all_generations():
    # the best individual is np.argmax over every evaluated individual (test_cem_meaning): the first of equals
    model = make_model(CEMTD3)
    first, later = np.full(3, 1.0), np.full(3, 2.0)
    model._update_best_individual(np.stack([first, later]), np.array([5.0, 4.0]), False)
    model._update_best_individual(np.stack([later, later]), np.array([5.0, 5.0]), False)
    np.testing.assert_array_equal(model.best_individual, first)
    assert model.best_fitness == 5.0
    model._update_best_individual(np.stack([first, later]), np.array([5.0, 6.0]), False)
    np.testing.assert_array_equal(model.best_individual, later)
