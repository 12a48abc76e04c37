"""ActionAverage and CEMTD3.mean_and_learner_policy(): the CEM mean and the learner acting together."""

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from tiny_cem import ALGOS, EPISODE_STEPS, POP_SIZE, make_model, one_torch_thread  # noqa: F401

from sb3_cem import CEMTD3
from sb3_cem.action_average import ActionAverage

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from cem_actors import other_actors


@pytest.mark.parametrize("algo", ALGOS)
def test_the_mean_and_learner_policy_acts_with_the_average_of_the_two_actions(algo):
    env = make_vec_env(lambda: gym.make("Pendulum-v1", max_episode_steps=EPISODE_STEPS), n_envs=3, seed=0)
    model = make_model(algo, env=env, rl_learner=True, n_grad=1, seed=0)
    model.learn(3 * (POP_SIZE + 1) * EPISODE_STEPS)
    observations = env.reset()
    mean_actions = model.mean_policy().predict(observations, deterministic=True)[0]
    learner_actions = model.learner_policy().predict(observations, deterministic=True)[0]
    assert not np.allclose(mean_actions, learner_actions)  # two different actors
    actions, state = model.mean_and_learner_policy().predict(observations)
    assert actions.shape == (3, 1) and actions.dtype == mean_actions.dtype and state is None
    np.testing.assert_allclose(actions, (mean_actions + learner_actions) / 2, rtol=1e-6)


def test_a_model_without_a_learner_has_no_mean_and_learner_policy():
    model = make_model(CEMTD3, seed=0)
    with pytest.raises(ValueError, match="This model has no persistent learner"):
        model.mean_and_learner_policy()


def test_fewer_than_two_policies_or_other_spaces_are_refused():
    model = make_model(CEMTD3, rl_learner=True, seed=0)
    with pytest.raises(ValueError, match="needs at least 2 policies, got 1"):
        ActionAverage([model.policy])
    other = CEMTD3("MlpPolicy", gym.make("MountainCarContinuous-v0"), pop_size=2, n_grad=1, policy_kwargs=dict(net_arch=[8]))
    with pytest.raises(ValueError, match="needs policies of one observation and action space"):
        ActionAverage([model.policy, other.policy])


def test_the_benchmarks_test_the_mean_the_learner_and_their_average_whichever_of_them_is_deployed():
    # the improved preset deploys the average; the runs of "mean_or_latest_learner" before it have the same rows
    for deploy in ("mean_or_latest_learner", "mean_and_learner"):
        assert set(other_actors(make_model(CEMTD3, rl_learner=True, deploy=deploy))) == {
            "cem_mean", "learner", "mean_and_learner"
        }, deploy  # fmt: skip
    assert set(other_actors(make_model(CEMTD3, deploy="mean"))) == set()
