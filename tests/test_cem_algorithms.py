"""SB3-contract tests for CEMTD3 and CEMDDPG at tiny budgets (Pendulum-v1 cut to 20-step episodes)."""

import os
import pathlib

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.td3.policies import TD3Policy
from tiny_cem import (
    ALGOS,
    EPISODE_STEPS,
    GENERATION_STEPS,
    POP_SIZE,
    TINY,
    fixed_reset_pendulum,
    make_model,
    one_torch_thread,  # noqa: F401  (autouse fixture)
    replayed_return,
    short_pendulum,
)

from sb3_cem import CEMDDPG, CEMTD3
from sb3_cem.cem_td3 import gradient_elite_count


def assert_same_state_dict(first: dict, second: dict) -> None:
    assert first.keys() == second.keys()
    for key in first:
        assert th.equal(first[key], second[key]), key


def assert_same_cem(first, second) -> None:
    for key in ("mean", "cov", "elite"):
        np.testing.assert_array_equal(getattr(first, key), getattr(second, key))
    assert first.damp == second.damp
    assert first.generation == second.generation
    assert first.rng.bit_generator.state == second.rng.bit_generator.state


class StepCounter(BaseCallback):
    """Counts callback events; returns False from on_step after ``stop_after`` steps."""

    def __init__(self, stop_after: int | None = None):
        super().__init__()
        self.stop_after = stop_after
        self.steps = self.training_starts = self.training_ends = self.rollouts = 0
        self.seen_locals: set[str] = set()

    def _on_training_start(self) -> None:
        self.training_starts += 1

    def _on_rollout_start(self) -> None:
        self.rollouts += 1

    def _on_step(self) -> bool:
        self.steps += 1
        self.seen_locals.update(self.locals)
        return self.stop_after is None or self.steps < self.stop_after

    def _on_training_end(self) -> None:
        self.training_ends += 1


# ---------------------------------------------------------------- save / load


@pytest.mark.parametrize("algo", ALGOS)
def test_save_load_round_trip_is_exact(algo, tmp_path):
    model = make_model(algo).learn(3 * GENERATION_STEPS)
    assert model.cem.generation == 3 and model._n_critic_updates > 0
    model.save(tmp_path / "model.zip")
    loaded = algo.load(tmp_path / "model.zip", env=short_pendulum())

    assert_same_state_dict(model.policy.state_dict(), loaded.policy.state_dict())
    assert_same_cem(model.cem, loaded.cem)
    np.testing.assert_array_equal(model.best_individual, loaded.best_individual)
    assert loaded.best_fitness == model.best_fitness
    assert loaded.num_timesteps == model.num_timesteps
    saved_optimizer, loaded_optimizer = model.critic.optimizer.state_dict(), loaded.critic.optimizer.state_dict()
    for index, state in saved_optimizer["state"].items():
        assert th.equal(state["exp_avg"], loaded_optimizer["state"][index]["exp_avg"])

    observations = np.stack([short_pendulum().observation_space.sample() for _ in range(5)])
    np.testing.assert_array_equal(model.predict(observations)[0], loaded.predict(observations)[0])
    np.testing.assert_array_equal(
        model.predict(observations, use_best_individual=True)[0],
        loaded.predict(observations, use_best_individual=True)[0],
    )


@pytest.mark.parametrize("algo", ALGOS)
def test_load_keeps_the_saved_cem_instead_of_a_fresh_one(algo, tmp_path):
    model = make_model(algo).learn(2 * GENERATION_STEPS)
    model.save(tmp_path / "model")
    fresh = make_model(algo)
    loaded = algo.load(tmp_path / "model")
    assert loaded.cem.generation == 2
    assert not np.array_equal(loaded.cem.mean, fresh.cem.mean)
    np.testing.assert_array_equal(loaded.cem.mean, model.cem.mean)
    # The mean actor is the loaded CEM mean, not the initial actor.
    actor_vector = th.nn.utils.parameters_to_vector(loaded.actor.parameters()).detach().numpy()
    np.testing.assert_array_equal(actor_vector, model.cem.mean.astype(np.float32))


@pytest.mark.parametrize("algo", ALGOS)
def test_learns_again_after_load(algo, tmp_path):
    model = make_model(algo).learn(2 * GENERATION_STEPS)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = algo.load(tmp_path / "model.zip", env=short_pendulum())
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.size() == model.replay_buffer.size() == 2 * GENERATION_STEPS

    mean_before = loaded.cem.mean.copy()
    critic_before = [parameter.clone() for parameter in loaded.critic.parameters()]
    loaded.learn(2 * GENERATION_STEPS, reset_num_timesteps=False)
    assert loaded.num_timesteps == 4 * GENERATION_STEPS
    assert loaded.cem.generation == 4
    assert loaded.replay_buffer.size() == 4 * GENERATION_STEPS
    assert not np.array_equal(loaded.cem.mean, mean_before)
    assert any(not th.equal(a, b) for a, b in zip(critic_before, loaded.critic.parameters(), strict=True))


def test_resuming_from_one_file_twice_gives_identical_runs(tmp_path):
    model = make_model(CEMTD3).learn(2 * GENERATION_STEPS)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    resumed = []
    for _ in range(2):
        loaded = CEMTD3.load(tmp_path / "model.zip", env=short_pendulum())
        loaded.load_replay_buffer(tmp_path / "buffer.pkl")
        resumed.append(loaded.learn(2 * GENERATION_STEPS, reset_num_timesteps=False))
    assert_same_state_dict(resumed[0].policy.state_dict(), resumed[1].policy.state_dict())
    assert_same_cem(resumed[0].cem, resumed[1].cem)


@pytest.mark.parametrize("algo", ALGOS)
def test_save_load_resume_is_bitwise_identical_to_an_uninterrupted_run(algo, tmp_path):
    # learn(A); save; load; learn(B) == learn(A + B): the CEM's RNG and the global torch / numpy / Python
    # generators (replay sampling, target noise) are restored; load() would otherwise reseed them. The env
    # is one whose resets do not use its RNG, as load() resets the env and its generator is not saved.
    uninterrupted = make_model(algo, env=fixed_reset_pendulum()).learn(4 * GENERATION_STEPS)

    model = make_model(algo, env=fixed_reset_pendulum()).learn(2 * GENERATION_STEPS)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    th.manual_seed(1234)  # anything in between must not matter
    np.random.seed(1234)
    del model
    resumed = algo.load(tmp_path / "model.zip", env=fixed_reset_pendulum())
    resumed.load_replay_buffer(tmp_path / "buffer.pkl")
    resumed.learn(2 * GENERATION_STEPS, reset_num_timesteps=False)

    assert resumed.num_timesteps == uninterrupted.num_timesteps
    assert_same_state_dict(uninterrupted.policy.state_dict(), resumed.policy.state_dict())
    assert_same_cem(uninterrupted.cem, resumed.cem)
    np.testing.assert_array_equal(uninterrupted.replay_buffer.actions, resumed.replay_buffer.actions)


def test_load_restores_the_global_generators_saved_with_the_model(tmp_path):
    model = make_model(CEMTD3).learn(GENERATION_STEPS)
    model.save(tmp_path / "model.zip")
    expected = (th.rand(3), np.random.rand(3))
    CEMTD3.load(tmp_path / "model.zip")
    th.testing.assert_close(th.rand(3), expected[0], rtol=0, atol=0)
    np.testing.assert_array_equal(np.random.rand(3), expected[1])


@pytest.mark.parametrize("algo", ALGOS)
def test_policy_save_load(algo, tmp_path):
    model = make_model(algo).learn(2 * GENERATION_STEPS)
    observations = np.stack([short_pendulum().observation_space.sample() for _ in range(4)])
    model.policy.save(tmp_path / "policy.pkl")
    policy = TD3Policy.load(tmp_path / "policy.pkl")
    np.testing.assert_array_equal(policy.predict(observations)[0], model.predict(observations)[0])

    model.best_policy().save(tmp_path / "best_policy.pkl")
    best = TD3Policy.load(tmp_path / "best_policy.pkl")
    best_actions = best.predict(observations)[0]
    np.testing.assert_array_equal(best_actions, model.predict(observations, use_best_individual=True)[0])
    assert not np.array_equal(best_actions, policy.predict(observations)[0])


# ---------------------------------------------------------------- atomic save, corrupt files


def test_crash_mid_save_leaves_the_previous_file_intact(tmp_path, monkeypatch):
    import stable_baselines3.common.base_class as base_class

    model = make_model(CEMTD3).learn(GENERATION_STEPS)
    path = tmp_path / "model.zip"
    model.save(path)
    saved_bytes = path.read_bytes()

    def crash_half_way(save_path, *args, **kwargs):
        with open(save_path, "wb") as file:
            file.write(b"PK\x03\x04 half an archive")
        raise KeyboardInterrupt("simulated crash mid-save")

    monkeypatch.setattr(base_class, "save_to_zip_file", crash_half_way)
    model.learn(GENERATION_STEPS, reset_num_timesteps=False)
    with pytest.raises(KeyboardInterrupt):
        model.save(path)

    assert path.read_bytes() == saved_bytes
    assert sorted(os.listdir(tmp_path)) == ["model.zip"]  # no temporary file left behind
    monkeypatch.undo()
    assert CEMTD3.load(path).cem.generation == 1


def test_save_appends_zip_like_sb3_and_replaces_atomically(tmp_path):
    model = make_model(CEMTD3)
    model.save(tmp_path / "model")
    first = (tmp_path / "model.zip").read_bytes()
    model.learn(GENERATION_STEPS)
    model.save(tmp_path / "model")
    assert (tmp_path / "model.zip").read_bytes() != first
    assert sorted(os.listdir(tmp_path)) == ["model.zip"]
    assert CEMTD3.load(tmp_path / "model").cem.generation == 1


def test_truncated_file_raises_an_error_naming_it(tmp_path):
    path = tmp_path / "model.zip"
    make_model(CEMTD3).save(path)
    content = path.read_bytes()
    path.write_bytes(content[: len(content) // 2])
    with pytest.raises(ValueError, match=str(path)):
        CEMTD3.load(path)


def test_corrupt_member_raises_an_error_naming_the_file(tmp_path):
    path = tmp_path / "model.zip"
    make_model(CEMTD3).save(path)
    content = bytearray(path.read_bytes())
    # Flip bytes inside the first member's data, leaving the zip directory intact.
    for offset in range(200, 260):
        content[offset] ^= 0xFF
    path.write_bytes(bytes(content))
    with pytest.raises(ValueError, match=str(path)):
        CEMTD3.load(path)


# ---------------------------------------------------------------- predict, determinism


@pytest.mark.parametrize("algo", ALGOS)
def test_predict_shapes_for_single_and_vectorised_observations(algo):
    model = make_model(algo).learn(GENERATION_STEPS)
    space = short_pendulum().observation_space
    single, _ = model.predict(space.sample())
    batch, _ = model.predict(np.stack([space.sample() for _ in range(7)]))
    best_batch, _ = model.predict(np.stack([space.sample() for _ in range(7)]), use_best_individual=True)
    assert single.shape == (1,)
    assert batch.shape == best_batch.shape == (7, 1)
    assert np.all(np.abs(batch) <= 2.0)  # Pendulum's torque bound


def test_predict_with_best_individual_before_learning_is_an_error():
    with pytest.raises(ValueError, match="learn"):
        make_model(CEMTD3).predict(np.zeros(3, dtype=np.float32), use_best_individual=True)


@pytest.mark.parametrize("algo", ALGOS)
def test_same_seed_gives_bitwise_identical_runs(algo):
    first = make_model(algo, seed=3).learn(3 * GENERATION_STEPS)
    second = make_model(algo, seed=3).learn(3 * GENERATION_STEPS)
    other = make_model(algo, seed=4).learn(3 * GENERATION_STEPS)
    assert_same_state_dict(first.policy.state_dict(), second.policy.state_dict())
    assert_same_cem(first.cem, second.cem)
    np.testing.assert_array_equal(first.replay_buffer.observations, second.replay_buffer.observations)
    assert not np.array_equal(first.cem.mean, other.cem.mean)


# ---------------------------------------------------------------- callbacks, logging


@pytest.mark.parametrize("algo", ALGOS)
def test_callback_sees_every_env_step_with_sb3_locals(algo):
    counter = StepCounter()
    model = make_model(algo).learn(2 * GENERATION_STEPS, callback=counter)
    assert counter.steps == model.num_timesteps == 2 * GENERATION_STEPS
    assert counter.training_starts == counter.training_ends == 1
    assert counter.rollouts == 2  # one rollout per generation
    assert {"new_obs", "rewards", "dones", "infos"} <= counter.seen_locals


@pytest.mark.parametrize("algo", ALGOS)
def test_callback_returning_false_stops_training_at_once(algo):
    counter = StepCounter(stop_after=GENERATION_STEPS + 7)
    model = make_model(algo).learn(10 * GENERATION_STEPS, callback=counter)
    assert counter.steps == model.num_timesteps == GENERATION_STEPS + 7
    assert model.cem.generation == 1  # the interrupted generation is not told to the CEM
    assert counter.training_ends == 1
    # Learning can go on: the interrupted generation is dropped and the env reset.
    model.learn(GENERATION_STEPS, reset_num_timesteps=False)
    assert model.cem.generation == 2


@pytest.mark.filterwarnings("ignore:rich is experimental")
@pytest.mark.parametrize("algo", ALGOS)
def test_progress_bar(algo, monkeypatch):
    from stable_baselines3.common import callbacks

    bars = []

    class RecordedBar(callbacks.tqdm):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            bars.append(self)

    monkeypatch.setattr(callbacks, "tqdm", RecordedBar)
    model = make_model(algo).learn(2 * GENERATION_STEPS, progress_bar=True)
    model.learn(GENERATION_STEPS, reset_num_timesteps=False, progress_bar=True)
    model.learn(GENERATION_STEPS, reset_num_timesteps=False)  # no bar
    assert model.num_timesteps == 4 * GENERATION_STEPS
    # one bar per learn(progress_bar=True), sized to that call's steps, advanced to them and closed
    closed = True  # tqdm disables a bar when it closes
    assert [(bar.total, bar.n, bar.disable) for bar in bars] == [
        (2 * GENERATION_STEPS, 2 * GENERATION_STEPS, closed),
        (GENERATION_STEPS, GENERATION_STEPS, closed),
    ]


@pytest.mark.parametrize("algo, folder", [(CEMTD3, "CEMTD3_1"), (CEMDDPG, "CEMDDPG_1")])
def test_tensorboard_folder_and_per_generation_scalars(algo, folder, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    make_model(algo, tensorboard_log=str(tmp_path)).learn(3 * GENERATION_STEPS)
    assert sorted(os.listdir(tmp_path)) == [folder]
    events = EventAccumulator(str(tmp_path / folder))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    per_generation = {
        "cem/fitness_best", "cem/fitness_mean", "cem/fitness_worst", "cem/fitness_elite_mean",
        "cem/std_mean", "cem/std_min", "cem/std_max", "cem/damp",
        "train/critic_updates", "train/actor_updates", "time/fps",
    }  # fmt: skip
    assert per_generation <= tags
    assert {"train/critic_loss", "train/actor_loss"} <= tags
    steps = [event.step for event in events.Scalars("cem/fitness_best")]
    assert steps == [GENERATION_STEPS, 2 * GENERATION_STEPS, 3 * GENERATION_STEPS]
    # Gradient generations (past learning_starts) only: how many improved individuals became elites.
    gradient_elites = [event.value for event in events.Scalars("cem/gradient_elites")]
    assert len(gradient_elites) == 2 and all(0 <= n <= TINY["n_grad"] for n in gradient_elites)
    best = [event.value for event in events.Scalars("cem/fitness_best")]
    worst = [event.value for event in events.Scalars("cem/fitness_worst")]
    assert all(b >= w for b, w in zip(best, worst, strict=True))


def test_eval_callback_scores_the_mean_actor_in_tensorboard(tmp_path, monkeypatch):
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.monitor import Monitor
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = make_model(CEMTD3, tensorboard_log=str(tmp_path))
    means = []  # the CEM mean as each generation starts: the mean actor during its rollouts
    original_ask = model.cem.ask

    def ask():
        means.append(model.cem.mean.copy())
        return original_ask()

    monkeypatch.setattr(model.cem, "ask", ask)
    evaluation = EvalCallback(Monitor(fixed_reset_pendulum()), eval_freq=GENERATION_STEPS, n_eval_episodes=2, verbose=0)
    model.learn(3 * GENERATION_STEPS, callback=evaluation)
    events = EventAccumulator(str(tmp_path / "CEMTD3_1"))
    events.Reload()
    scalars = events.Scalars("eval/mean_reward")
    assert [event.step for event in scalars] == [GENERATION_STEPS, 2 * GENERATION_STEPS, 3 * GENERATION_STEPS]
    # each evaluation, on its generation's last env step, scored an actor built from the CEM mean of that generation
    # (a gradient generation included), replayed here on the same fixed-reset episodes
    expected = [replayed_return(model, mean) for mean in means]
    assert [event.value for event in scalars] == pytest.approx(expected, rel=1e-5)
    assert len(set(expected)) == 3  # three different actors: scoring a stale one would show


# ---------------------------------------------------------------- the algorithm


@pytest.mark.parametrize(
    "budget, policy_delay, critic_updates, actor_updates",
    [
        # steps = 80 env steps per generation, n_grad = 2
        ("reference", 1, 2 * (80 // 2), 2 * 80),
        ("paper", 1, 2 * (2 * 80 // 2), 2 * (2 * 80 // 2)),
        ("reference", 2, 2 * (80 // 2), 2 * (80 // 2)),
    ],
)
def test_gradient_budget_per_generation(budget, policy_delay, critic_updates, actor_updates):
    model = make_model(CEMTD3, gradient_budget=budget, policy_delay=policy_delay, learning_starts=0)
    model.learn(GENERATION_STEPS)  # first generation: nothing collected yet, no gradient steps
    assert model._n_critic_updates == model._n_actor_updates == 0
    model.learn(GENERATION_STEPS, reset_num_timesteps=False)
    assert model._n_critic_updates == critic_updates
    assert model._n_actor_updates == actor_updates


def test_before_learning_starts_individuals_are_evaluated_and_told_without_gradients():
    model = make_model(CEMTD3, learning_starts=10 * GENERATION_STEPS)
    initial_mean = model.cem.mean.copy()
    model.learn(2 * GENERATION_STEPS)
    assert model._n_critic_updates == model._n_actor_updates == 0
    assert model.cem.generation == 2
    assert model.replay_buffer.size() == 2 * GENERATION_STEPS
    assert not np.array_equal(model.cem.mean, initial_mean)


@pytest.mark.parametrize("n_grad", [1, 2])
def test_only_the_first_n_grad_individuals_get_gradient_steps(monkeypatch, n_grad):
    model = make_model(CEMTD3, learning_starts=0, n_grad=n_grad)
    model.learn(GENERATION_STEPS)
    told = {}
    original_tell = model.cem.tell

    def spy_tell(solutions, fitness):
        told["solutions"] = np.array(solutions)
        original_tell(solutions, fitness)

    asked = {}
    original_ask = model.cem.ask

    def spy_ask():
        asked["population"] = original_ask()
        return asked["population"]

    monkeypatch.setattr(model.cem, "ask", spy_ask)
    monkeypatch.setattr(model.cem, "tell", spy_tell)
    model.learn(GENERATION_STEPS, reset_num_timesteps=False)
    sampled = asked["population"].astype(np.float32)
    changed = [not np.array_equal(told["solutions"][i], sampled[i]) for i in range(POP_SIZE)]
    assert changed == [i < n_grad for i in range(POP_SIZE)]


def test_fitness_is_the_episode_return_of_each_individual(monkeypatch):
    model = make_model(CEMTD3, n_eval_episodes=2)
    recorded = {}
    original_tell = model.cem.tell

    def spy_tell(solutions, fitness):
        recorded["fitness"] = np.array(fitness)
        original_tell(solutions, fitness)

    monkeypatch.setattr(model.cem, "tell", spy_tell)
    model.learn(1)
    assert model.num_timesteps == 2 * GENERATION_STEPS
    rewards = model.replay_buffer.rewards[: 2 * GENERATION_STEPS, 0].reshape(POP_SIZE, 2, EPISODE_STEPS)
    np.testing.assert_allclose(recorded["fitness"], rewards.sum(axis=2).mean(axis=1), rtol=1e-5)
    assert model.best_fitness == pytest.approx(recorded["fitness"].max())


def test_cem_ddpg_is_cem_td3_without_its_tricks():
    td3, ddpg = make_model(CEMTD3), make_model(CEMDDPG)
    assert len(td3.critic.q_networks) == 2 and len(ddpg.critic.q_networks) == 1
    assert (td3.policy_delay, td3.target_policy_noise, td3.target_noise_clip) == (1, 0.2, 0.5)
    assert (ddpg.policy_delay, ddpg.target_policy_noise) == (1, 0.0)


def test_user_policy_kwargs_are_not_modified():
    policy_kwargs = dict(net_arch=[8])
    CEMDDPG("MlpPolicy", "Pendulum-v1", policy_kwargs=policy_kwargs)
    assert policy_kwargs == dict(net_arch=[8])


def test_defaults_follow_the_reference_code():
    model = CEMTD3("MlpPolicy", "Pendulum-v1")
    assert (model.pop_size, model.n_grad, model.batch_size, model.learning_starts) == (10, 5, 100, 10_000)
    assert (model.learning_rate, model.tau, model.gamma, model.gradient_budget) == (1e-3, 0.005, 0.99, "reference")
    assert (model.cem.cov[0], model.cem.damp, model.cem.damp_limit) == (1e-3, 1e-3, 1e-5)
    assert [layer.out_features for layer in model.actor.mu if isinstance(layer, th.nn.Linear)] == [400, 300, 1]


def test_parallel_envs_evaluate_one_individual_per_env():
    counter = StepCounter()
    env = make_vec_env(short_pendulum, n_envs=2, seed=0)
    model = CEMTD3("MlpPolicy", env, seed=0, **TINY)
    model.learn(2 * GENERATION_STEPS, callback=counter)
    # 4 individuals on 2 envs with equal episode lengths: 2 rounds of 20 steps per generation.
    assert model.num_timesteps == 2 * GENERATION_STEPS
    assert counter.steps == model.num_timesteps // 2
    assert model.cem.generation == 2
    assert model._n_critic_updates > 0
    assert model.predict(np.zeros((2, 3), dtype=np.float32))[0].shape == (2, 1)


def test_parallel_envs_with_unequal_episodes_keep_scoring_whole_episodes():
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv([lambda steps=steps: Monitor(gym.make("Pendulum-v1", max_episode_steps=steps)) for steps in (20, 25)])
    model = CEMTD3("MlpPolicy", env, seed=0, **TINY)
    # env 0 scores individuals 0 and 2 (steps 0-40), env 1 individuals 1 and 3 (steps 0-50);
    # env 0 runs the mean actor for its last 10 steps, unscored, and is reset before the next generation.
    for generation in (1, 2):
        model.learn(1, reset_num_timesteps=False)
        assert model.num_timesteps == generation * 2 * 50
        assert model._last_generation_steps == 20 + 25 + 20 + 25
        assert model.cem.generation == generation


class NanRewardAfter(gym.Wrapper):
    def __init__(self, env: gym.Env, steps: int):
        super().__init__(env)
        self.countdown = steps

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.countdown -= 1
        return observation, (np.nan if self.countdown < 0 else reward), terminated, truncated, info


def test_non_finite_fitness_raises_naming_the_generation():
    model = CEMTD3("MlpPolicy", NanRewardAfter(short_pendulum(), GENERATION_STEPS), seed=0, **TINY)
    with pytest.raises(FloatingPointError, match=r"^CEM-RL generation 1: a fitness value is not finite"):
        model.learn(3 * GENERATION_STEPS)


def test_non_finite_cem_mean_raises_naming_the_generation():
    model = make_model(CEMTD3).learn(GENERATION_STEPS)
    model.cem.mean[0] = np.nan
    with pytest.raises(FloatingPointError, match="generation 1: a sampled population member"):
        model.learn(GENERATION_STEPS, reset_num_timesteps=False)


def test_cem_mean_made_non_finite_by_tell_raises_naming_the_generation(monkeypatch):
    model = make_model(CEMTD3).learn(GENERATION_STEPS)
    tell = model.cem.tell

    def tell_then_break_the_mean(population, fitness):
        tell(population, fitness)
        model.cem.mean[-1] = np.inf

    monkeypatch.setattr(model.cem, "tell", tell_then_break_the_mean)
    with pytest.raises(FloatingPointError, match="generation 1: the CEM mean"):
        model.learn(GENERATION_STEPS, reset_num_timesteps=False)


@pytest.mark.parametrize("algo", ALGOS)
def test_gradient_steps_on_a_non_finite_critic_raise_naming_the_generation(algo):
    model = make_model(algo).learn(GENERATION_STEPS)
    assert model.num_timesteps > model.learning_starts  # the next generation does gradient steps
    with th.no_grad():
        for parameter in model.critic.parameters():
            parameter.fill_(np.nan)
    with pytest.raises(FloatingPointError, match="generation 1: a population member after gradient steps"):
        model.learn(GENERATION_STEPS, reset_num_timesteps=False)


@pytest.mark.parametrize(
    "fitness, expected",
    [([5.0, 1.0, 9.0, 3.0], 1), ([9.0, 8.0, 1.0, 2.0], 2), ([1.0, 2.0, 8.0, 9.0], 0), ([4.0, 4.0, 4.0, 4.0], 2)],
)
def test_gradient_elite_count_matches_the_elites_tell_keeps(fitness, expected):
    assert gradient_elite_count(np.array(fitness), parents=2, n_grad=2) == expected


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"pop_size": 1}, r"pop_size must be an integer >= 2, got 1"),
        ({"pop_size": 4.0}, r"pop_size must be an integer >= 2, got 4.0"),
        ({"n_grad": -1}, r"n_grad must be an integer in \[0, 10\], got -1"),
        ({"pop_size": 4, "n_grad": 5}, r"n_grad must be an integer in \[0, 4\], got 5"),
        ({"n_grad": 1.5}, r"n_grad must be an integer in \[0, 10\], got 1.5"),
        ({"n_grad": True}, r"n_grad must be an integer in \[0, 10\], got True"),
        ({"sigma_init": 0.0}, "sigma_init"),
        ({"damp": -1e-3}, "damp"),
        ({"damp_limit": -1e-5}, "damp_limit"),
        ({"batch_size": 0}, r"batch_size must be an integer >= 1, got 0"),
        ({"batch_size": 64.5}, r"batch_size must be an integer >= 1, got 64.5"),
        ({"buffer_size": 1e6}, r"buffer_size must be an integer >= 1, got 1000000.0"),
        ({"tau": -0.1}, r"tau must be in \[0, 1\], got -0.1"),
        ({"tau": 2.0}, "tau"),
        ({"gamma": 1.5}, "gamma"),
        ({"gamma": -0.1}, "gamma"),
        ({"policy_delay": 0}, r"policy_delay must be an integer >= 1, got 0"),
        ({"n_eval_episodes": 0}, r"n_eval_episodes must be an integer >= 1, got 0"),
        ({"n_eval_episodes": 2.0}, r"n_eval_episodes must be an integer >= 1, got 2.0"),
        ({"gradient_budget": "both"}, "gradient_budget"),
        ({"learning_starts": -1}, "learning_starts"),
        ({"flush_denormal": "yes"}, r"flush_denormal must be True or False, got 'yes'"),
    ],
)
def test_invalid_arguments_raise_value_error_naming_them(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CEMTD3("MlpPolicy", "Pendulum-v1", **kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"tau": 1.0},
        {"tau": 0.0},  # SB3 accepts it (target networks frozen)
        {"gamma": 0.0},
        {"gamma": 1.0},
        {"n_grad": 0},
        {"pop_size": 2, "n_grad": 2},
        {"pop_size": np.int64(4), "n_grad": np.int64(2)},
        {"learning_starts": 1e3},
    ],
)
def test_boundary_arguments_are_accepted(kwargs):
    model = CEMTD3("MlpPolicy", "Pendulum-v1", **kwargs)
    for name, value in kwargs.items():
        assert getattr(model, name) == value, name
    assert model.cem.pop_size == model.pop_size


def test_invalid_arguments_of_cem_ddpg_are_rejected_too():
    with pytest.raises(ValueError, match="pop_size"):
        CEMDDPG("MlpPolicy", "Pendulum-v1", pop_size=0)


def test_discrete_action_spaces_are_rejected_as_in_sb3():
    with pytest.raises(AssertionError, match="only supports"):
        CEMTD3("MlpPolicy", "CartPole-v1")


def test_model_file_path_is_a_path(tmp_path):
    # pathlib.Path and str paths both work for save and load
    model = make_model(CEMDDPG)
    model.save(str(tmp_path / "as_str.zip"))
    model.save(pathlib.Path(tmp_path / "as_path.zip"))
    assert CEMDDPG.load(str(tmp_path / "as_path.zip")).cem.generation == 0
