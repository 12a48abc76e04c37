"""SB3 arguments and settings that CEM-RL honours, or refuses with a reason (the SB3-contract issue)."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.noise import NormalActionNoise
from tiny_cem import ALGOS, GENERATION_STEPS, make_model, one_torch_thread  # noqa: F401


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"train_freq": 1}, r"train_freq=1: CEM-RL collects whole generations .*gradient_budget"),
        ({"gradient_steps": -1}, r"gradient_steps=-1: CEM-RL collects whole generations"),
        ({"action_noise": NormalActionNoise(np.zeros(1), np.ones(1))}, r"action_noise=.*noise-free episodes"),
    ],
)
def test_sb3_rollout_arguments_are_refused_with_the_reason(algo, kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_model(algo, **kwargs)


@pytest.mark.parametrize("algo", ALGOS)
def test_tau_zero_is_accepted_and_freezes_the_target_networks(algo):
    model = make_model(algo, tau=0.0)
    critic_target = {k: v.clone() for k, v in model.critic_target.state_dict().items()}
    model.learn(3 * GENERATION_STEPS)
    assert model._n_critic_updates > 0
    for key, value in model.critic_target.state_dict().items():
        assert th.equal(value, critic_target[key]), key


def test_a_shared_features_extractor_with_parameters_is_refused():
    env = FakeImageEnv(action_dim=2, screen_height=36, screen_width=36, n_channels=1, discrete=False)
    kwargs = dict(buffer_size=200, learning_starts=10, pop_size=2, n_grad=1)
    policy_kwargs = dict(features_extractor_kwargs=dict(features_dim=8), share_features_extractor=True)
    with pytest.raises(ValueError, match=r"share_features_extractor=True .* would overwrite the critic.s trained extractor"):
        ALGOS[0]("CnnPolicy", env, policy_kwargs=policy_kwargs, **kwargs)


def test_a_shared_features_extractor_without_parameters_is_harmless_and_accepted():
    model = make_model(ALGOS[0], policy_kwargs=dict(net_arch=[16, 16], share_features_extractor=True))
    model.learn(2 * GENERATION_STEPS)
    assert model.cem.generation == 2


@pytest.mark.parametrize("algo", ALGOS)
def test_an_env_whose_episodes_never_end_is_a_clear_error_not_an_endless_loop(algo):
    import gymnasium as gym

    never_ending = gym.make("Pendulum-v1").unwrapped  # no TimeLimit: Pendulum never terminates
    model = make_model(algo, env=never_ending, episode_step_limit=500)
    message = (
        "an episode of individual 0 has run 500 steps without ending (episode_step_limit=500): CEM-RL scores whole "
        "episodes; give the env a time limit (gymnasium.wrappers.TimeLimit, max_episode_steps) or raise "
        "episode_step_limit"
    )
    with pytest.raises(ValueError) as error:
        model.learn(1000)
    assert str(error.value) == message


def test_episode_step_limit_is_checked():
    with pytest.raises(ValueError, match="episode_step_limit must be an integer >= 1, got 0"):
        make_model(ALGOS[0], episode_step_limit=0)
