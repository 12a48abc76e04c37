"""
Per-generation diagnostics of CEM-RL: do the gradient-improved actors help, and is the critic right?

They answer the questions behind the learning issue: whether the improved individuals enter the elite
(``gradient_elite_count``), how they compare with the plain samples, whether their actions sit at the box
limits, whether the critic's value of the mean actor matches what the mean actor earns, and how many of the
mean actor's hidden units are dead. None of them draws from the global random generators, so a run with
diagnostics is bitwise the same as one without.
"""

from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from stable_baselines3.td3.policies import Actor
from torch import nn


def gradient_elite_count(fitness: np.ndarray, parents: int, n_grad: int) -> int:
    """
    How many of the gradient-improved individuals (the first ``n_grad`` of the population) are among the
    ``parents`` elites that ``SepCEM.tell`` keeps (the same stable order). When none is, the generation's
    gradient steps did not move the CEM mean at all.

    :param fitness: the generation's fitness values, in population order
    :param parents: number of elites
    :param n_grad: number of gradient-improved individuals
    :return: the count, in [0, min(parents, n_grad)]
    """
    elites = np.argsort(-fitness, kind="stable")[:parents]
    return int(np.sum(elites < n_grad))


def discounted_return(rewards: np.ndarray, gamma: float) -> float:
    """
    :param rewards: one episode's rewards from its first step on
    :param gamma: discount factor
    :return: ``sum_t gamma^t r_t``, the Monte-Carlo value of the episode's first state (truncated where the
        episode was: a time-limited episode's value is underestimated near its end)
    """
    return float(np.sum(np.asarray(rewards, dtype=np.float64) * gamma ** np.arange(len(rewards))))


def dead_unit_fraction(actor: Actor, observations: th.Tensor) -> float:
    """
    :param actor: an SB3 actor whose ``mu`` is a sequence of linear layers and activations
    :param observations: a minibatch of (preprocessed) observations
    :return: the fraction of its hidden units (the outputs of every activation but the last) that are exactly
        zero on every observation of the minibatch
    """
    with th.no_grad():
        features = actor.extract_features(observations, actor.features_extractor)
        activations = [i for i, module in enumerate(actor.mu) if not isinstance(module, nn.Linear)][:-1]
        dead = units = 0
        for index, module in enumerate(actor.mu):
            features = module(features)
            if index in activations:
                dead += int(th.all(features == 0, dim=0).sum())
                units += features.shape[1]
    return dead / units if units else 0.0


def replay_observations(
    replay_buffer: ReplayBuffer, batch_size: int, seed: int, vec_normalize: VecNormalize | None
) -> np.ndarray:
    """
    A minibatch of stored observations drawn with a generator of its own (SB3's ``sample`` draws from numpy's
    global one, whose stream training must keep).

    :param replay_buffer: the buffer (1-D Box observations)
    :param batch_size: observations to draw
    :param seed: seed of the draw
    :param vec_normalize: the training env's VecNormalize, if any (observations are normalised as SB3 does)
    :return: array ``(batch_size, obs_dim)``
    """
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, replay_buffer.size(), size=batch_size)
    envs = rng.integers(0, replay_buffer.n_envs, size=batch_size)
    observations = replay_buffer.observations[rows, envs]
    return vec_normalize.normalize_obs(observations) if vec_normalize is not None else observations


def make_probe_env(env: VecEnv) -> gym.Env | None:
    """
    :param env: the training env
    :return: a fresh env made from the training env's registered spec (the same id and keyword arguments),
        for the mean actor's diagnostic episode, or None when the env is not registered (an env may carry a
        spec of its own that names no registered id, as SB3's BitFlippingEnv does) or when the env made has other
        observation or action spaces than the training env (a wrapper applied after ``gym.make``, which the spec
        does not know). A wrapper that keeps the spaces but changes rewards or dynamics is not seen.
    """
    spec = env.get_attr("spec", indices=[0])[0]
    if spec is None or spec.id not in gym.registry:
        return None
    # Not gym.make(spec): that would also re-create the training env's wrappers, which SB3's Monitor forbids.
    probe = gym.make(spec.id, max_episode_steps=spec.max_episode_steps, **spec.kwargs)
    if probe.observation_space != env.observation_space or probe.action_space != env.action_space:
        probe.close()
        return None
    return probe


def probe_episode(
    env: gym.Env,
    actor: Actor,
    critic: ContinuousCritic,
    policy: Any,
    gamma: float,
    seed: int,
    vec_normalize: VecNormalize | None,
) -> tuple[float, float]:
    """
    Run the mean actor for one noise-free episode on the probe env (not stored, not counted as training steps,
    as the reference's evaluation of the mean actor) and compare the critic's value of its first state with
    what the episode earned.

    :param env: the probe env (see ``make_probe_env``)
    :param actor: the CEM mean actor
    :param critic: the critic; its first Q-network is read
    :param policy: the algorithm's policy (observation preprocessing and action scaling)
    :param gamma: discount factor
    :param seed: reset seed of the episode
    :param vec_normalize: the training env's VecNormalize, if any
    :return: ``Q1(s0, actor(s0))`` and the discounted return realised from ``s0``
    """

    def to_tensor(observation: np.ndarray) -> th.Tensor:
        if vec_normalize is not None:
            observation = vec_normalize.normalize_obs(observation)
        return policy.obs_to_tensor(observation)[0]

    observation, _ = env.reset(seed=seed)
    with th.no_grad():
        first = to_tensor(observation)
        q_estimate = float(critic.q1_forward(first, actor(first)).item())
        rewards = []
        done = False
        while not done:
            action = policy.unscale_action(actor(to_tensor(observation)).cpu().numpy())[0]
            observation, reward, terminated, truncated, _ = env.step(action)
            rewards.append(float(reward))
            done = terminated or truncated
    return q_estimate, discounted_return(np.array(rewards), gamma)


def improved_and_sample_means(values: np.ndarray, n_improved: int) -> tuple[float, float]:
    """
    :param values: one value per individual, the improved ones first
    :param n_improved: how many were improved by gradient steps
    :return: the mean over the improved individuals and over the others (NaN for an empty group)
    """
    improved, samples = values[:n_improved], values[n_improved:]
    return (float(np.mean(improved)) if len(improved) else np.nan, float(np.mean(samples)) if len(samples) else np.nan)
