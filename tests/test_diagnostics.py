"""The per-generation diagnostics of CEM-RL (sb3_cem.diagnostics), on tiny runs."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv
from tiny_cem import ALGOS, EPISODE_STEPS, GENERATION_STEPS, make_model, one_torch_thread  # noqa: F401

from sb3_cem import CEMTD3
from sb3_cem.diagnostics import dead_unit_fraction, discounted_return, make_probe_env, probe_episode
from sb3_cem.population import SATURATION_MARGIN

DIAGNOSTIC_TAGS = (
    "cem/improved_fitness_mean",
    "cem/sample_fitness_mean",
    "cem/improved_episode_length_mean",
    "cem/improved_action_saturation",
    "cem/q_estimate",
    "cem/q_mc_return",
    "cem/dead_units",
)


def registered_short_pendulum() -> gym.Env:
    """:return: Pendulum-v1 with 20-step episodes, made from the registry (so that its spec can be re-made)"""
    return gym.make("Pendulum-v1", max_episode_steps=EPISODE_STEPS)


class RecordedResults:
    """Wraps ``model._evaluate_population`` and keeps every generation's result and its buffer rows."""

    def __init__(self, model):
        self.results, self.buffer_rows = [], []
        original = model._evaluate_population

        def spy(population, callback, noise=None):
            start = model.replay_buffer.pos
            result = original(population, callback, noise)
            self.results.append(result)
            self.buffer_rows.append((start, model.replay_buffer.pos))
            return result

        model._evaluate_population = spy


@pytest.mark.parametrize("algo", ALGOS)
def test_every_diagnostic_tag_is_in_tensorboard_once_per_gradient_generation(algo, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = make_model(algo, env=registered_short_pendulum(), tensorboard_log=str(tmp_path))
    model.learn(4 * GENERATION_STEPS)
    events = EventAccumulator(str(next(tmp_path.iterdir())))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert set(DIAGNOSTIC_TAGS) <= tags
    # learning_starts=40: generations 2..4 have gradient steps, every generation has the others
    assert len(events.Scalars("cem/improved_fitness_mean")) == 3
    assert len(events.Scalars("cem/q_estimate")) == len(events.Scalars("cem/dead_units")) == 4


def recorded_values(monkeypatch) -> dict:
    """:return: a dict that receives every value the SB3 logger records from now on (the last one per key)"""
    from stable_baselines3.common.logger import Logger

    values, original = {}, Logger.record

    def record(self, key, value, exclude=None):
        values[key] = value
        original(self, key, value, exclude)

    monkeypatch.setattr(Logger, "record", record)
    return values


def test_improved_and_sample_statistics_are_those_of_their_own_rollouts(monkeypatch):
    model = make_model(CEMTD3, env=registered_short_pendulum(), learning_starts=0, n_grad=2)
    recorded = RecordedResults(model)
    model.learn(GENERATION_STEPS)  # generation 1 has no gradient steps (its buffer is empty)
    values = recorded_values(monkeypatch)
    model.learn(GENERATION_STEPS, reset_num_timesteps=False)
    result = recorded.results[-1]
    # 20-step episodes that never end early: every individual ran EPISODE_STEPS steps
    assert np.array_equal(result.episode_lengths, [EPISODE_STEPS] * 4)
    assert values["cem/improved_fitness_mean"] == pytest.approx(np.mean(result.fitness[:2]))
    assert values["cem/sample_fitness_mean"] == pytest.approx(np.mean(result.fitness[2:]))
    # saturation: the fraction of stored action components (one env: individual i's rows are the i-th block)
    start, end = recorded.buffer_rows[-1]
    actions = model.replay_buffer.actions[start:end, 0].reshape(4, EPISODE_STEPS, -1)
    expected = np.mean(np.abs(actions) >= 1 - SATURATION_MARGIN, axis=(1, 2))
    assert np.allclose(result.action_saturation, expected)
    assert values["cem/improved_action_saturation"] == pytest.approx(np.mean(expected[:2]))


def test_saturation_counts_actions_at_the_box_limits():
    model = make_model(CEMTD3, env=registered_short_pendulum(), learning_starts=10**6, n_grad=0)
    # a mean actor whose output layer's bias drives tanh to +1: every individual saturates (sigma is tiny)
    with th.no_grad():
        model.actor.mu[-2].bias.fill_(20.0)
    model.cem.mean = th.nn.utils.parameters_to_vector(model.actor.parameters()).detach().numpy().astype(np.float64)
    recorded = RecordedResults(model)
    model.learn(GENERATION_STEPS)
    assert np.all(recorded.results[0].action_saturation == 1.0)


def test_episode_lengths_are_per_episode_when_each_individual_runs_several_episodes():
    # 20-step episodes that never end early, 3 of them per individual: each individual's mean episode length is 20
    model = make_model(CEMTD3, env=registered_short_pendulum(), learning_starts=10**6, n_grad=0, n_eval_episodes=3)
    recorded = RecordedResults(model)
    model.learn(3 * GENERATION_STEPS)
    assert np.array_equal(recorded.results[0].episode_lengths, [EPISODE_STEPS] * model.pop_size)
    assert recorded.results[0].steps == 3 * EPISODE_STEPS * model.pop_size


@pytest.mark.parametrize(
    "action, saturated",
    [(1.0 - SATURATION_MARGIN, 1.0), (-(1.0 - SATURATION_MARGIN), 1.0), (1.0 - 1.5 * SATURATION_MARGIN, 0.0)],
)
def test_an_action_at_the_saturation_margin_is_saturated_and_one_inside_it_is_not(action, saturated, monkeypatch):
    # "within SATURATION_MARGIN of the box limits" includes the margin itself
    model = make_model(CEMTD3, env=registered_short_pendulum(), learning_starts=10**6, n_grad=0)
    monkeypatch.setattr(model, "_population_actions", lambda assignment: np.full((len(assignment), 1), action, np.float32))
    recorded = RecordedResults(model)
    model.learn(GENERATION_STEPS)
    assert np.all(recorded.results[0].action_saturation == saturated)


def test_discounted_return_weights_rewards_by_powers_of_gamma():
    assert discounted_return(np.array([1.0, 1.0, 1.0]), 0.5) == pytest.approx(1.75)
    assert discounted_return(np.array([2.0, -4.0]), 0.9) == pytest.approx(2.0 - 3.6)


def test_probe_episode_compares_the_critics_value_with_the_mean_actors_realised_return():
    model = make_model(CEMTD3, env=registered_short_pendulum(), learning_starts=40)
    model.learn(3 * GENERATION_STEPS)
    env = gym.make("Pendulum-v1", max_episode_steps=EPISODE_STEPS)
    q_estimate, q_mc_return = probe_episode(env, model.actor, model.critic, model.policy, model.gamma, 7, None)
    # by hand: the mean actor's deterministic episode from reset(seed=7)
    observation, _ = env.reset(seed=7)
    first = th.as_tensor(observation[None])
    with th.no_grad():
        assert q_estimate == pytest.approx(model.critic.q1_forward(first, model.actor(first)).item())
    rewards = []
    for _ in range(EPISODE_STEPS):
        action, _ = model.predict(observation, deterministic=True)
        observation, reward, *_ = env.step(action)
        rewards.append(reward)
    assert q_mc_return == pytest.approx(sum(r * model.gamma**t for t, r in enumerate(rewards)))


def test_with_a_learner_the_critic_is_also_compared_with_the_learners_own_return(monkeypatch):
    values = recorded_values(monkeypatch)
    model = make_model(CEMTD3, env=registered_short_pendulum(), rl_learner=True, n_grad=1, learning_starts=40)
    model.learn(3 * GENERATION_STEPS)
    # the last generation's probe episodes start from reset(seed=generations told so far), as the mean actor's
    env = gym.make("Pendulum-v1", max_episode_steps=EPISODE_STEPS)
    observation, _ = env.reset(seed=model.cem.generation)
    first = th.as_tensor(observation[None])
    with th.no_grad():
        learner_q = model.critic.q1_forward(first, model.learner_actor(first)).item()
        mean_q = model.critic.q1_forward(first, model.actor(first)).item()
    assert values["cem/learner_q_estimate"] == pytest.approx(learner_q)
    assert values["cem/q_estimate"] == pytest.approx(mean_q) and learner_q != pytest.approx(mean_q)
    learner = model.learner_policy()
    rewards = []
    for _ in range(EPISODE_STEPS):
        action, _ = learner.predict(observation, deterministic=True)
        observation, reward, *_ = env.step(action)
        rewards.append(reward)
    assert values["cem/learner_q_mc_return"] == pytest.approx(sum(r * model.gamma**t for t, r in enumerate(rewards)))


def test_dead_units_are_the_hidden_units_that_are_zero_on_the_whole_minibatch():
    model = make_model(CEMTD3, policy_kwargs=dict(net_arch=[4, 4]))
    first, second = model.actor.mu[0], model.actor.mu[2]
    with th.no_grad():
        first.weight.zero_()
        first.bias.copy_(th.tensor([-1.0, -1.0, 1.0, 1.0]))  # two dead units
        second.weight.zero_()
        second.bias.copy_(th.tensor([-1.0, 1.0, 1.0, 1.0]))  # one dead unit
    observations = th.randn(32, 3)
    assert dead_unit_fraction(model.actor, observations) == pytest.approx(3 / 8)


@pytest.mark.parametrize("schedule", ["sequential", "batched"])
def test_diagnostics_leave_training_bitwise_the_same(schedule):
    runs = []
    for diagnostics in (False, True):
        model = make_model(CEMTD3, env=registered_short_pendulum(), diagnostics=diagnostics, gradient_schedule=schedule)
        model.learn(4 * GENERATION_STEPS)
        runs.append((model.cem.mean.copy(), model.cem.cov.copy(), model.critic.state_dict()))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
    for key, value in runs[0][2].items():
        assert th.equal(value, runs[1][2][key]), key


def test_diagnostics_must_be_a_bool():
    with pytest.raises(ValueError, match="diagnostics must be True or False, got 'yes'"):
        make_model(CEMTD3, diagnostics="yes")


def test_diagnostics_cost_benchmark_smoke_times_each_generation(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    command = [sys.executable, "benchmarks/diagnostics_cost.py", "--smoke", "--out", str(tmp_path)]
    result = subprocess.run(command, cwd=repo, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((tmp_path / "diagnostics_cost.json").read_text())
    assert [row["gradient"] for row in summary["rows"]] == [False, True]
    assert all(0 < row["diagnostics_s"] < row["generation_s"] for row in summary["rows"])
    assert "| 2 | True |" in (tmp_path / "diagnostics_cost.txt").read_text()


def test_sample_fitness_leaves_the_learner_out(monkeypatch):
    model = make_model(CEMTD3, env=registered_short_pendulum(), rl_learner=True, n_grad=1)
    recorded = RecordedResults(model)
    model.learn(GENERATION_STEPS)
    values = recorded_values(monkeypatch)
    model.learn(GENERATION_STEPS, reset_num_timesteps=False)
    fitness = recorded.results[-1].fitness  # improved sample, 2 samples, the learner
    assert values["cem/improved_fitness_mean"] == pytest.approx(fitness[0])
    assert values["cem/sample_fitness_mean"] == pytest.approx(np.mean(fitness[1:3]))
    assert values["cem/learner_fitness"] == pytest.approx(fitness[3])


def test_an_env_with_an_unregistered_spec_trains_without_the_probe_episode(monkeypatch):
    """SB3's BitFlippingEnv sets a spec of its own whose id is not registered: the probe episode is skipped."""
    from gymnasium.envs.classic_control.pendulum import PendulumEnv
    from gymnasium.envs.registration import EnvSpec
    from gymnasium.wrappers import TimeLimit
    from stable_baselines3.common.logger import Logger

    class UnregisteredPendulum(PendulumEnv):
        spec = EnvSpec("NotRegistered-v0", "no-entry-point")

    model = make_model(CEMTD3, env=TimeLimit(UnregisteredPendulum(), EPISODE_STEPS))
    assert model.env.get_attr("spec")[0].id == "NotRegistered-v0"
    recorded = []
    monkeypatch.setattr(Logger, "record", lambda self, key, *args, **kwargs: recorded.append(key))
    model.learn(2 * GENERATION_STEPS)
    assert "cem/dead_units" in recorded  # the other diagnostics are there
    assert "cem/q_estimate" not in recorded and "cem/q_mc_return" not in recorded


def test_the_probe_episode_is_left_out_for_an_env_wrapped_after_gym_make_with_other_spaces(monkeypatch):
    # the registry re-makes Pendulum-v1 without the wrapper: its (3,) observations are not the policy's (3, 1)
    env = gym.wrappers.ReshapeObservation(registered_short_pendulum(), (3, 1))
    assert make_probe_env(DummyVecEnv([lambda: registered_short_pendulum()])) is not None
    assert make_probe_env(DummyVecEnv([lambda: env])) is None
    model = make_model(CEMTD3, env=env)
    values = recorded_values(monkeypatch)
    model.learn(3 * GENERATION_STEPS)  # trains, with the other diagnostics
    assert "cem/sample_fitness_mean" in values and "cem/q_estimate" not in values
