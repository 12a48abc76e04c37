"""
A generation's rollouts on Ray actors (``rollout_workers=N``), for simulators whose episodes are expensive: each
Ray actor holds one env, made from the training env's registered spec, and runs the individuals given to it (entry
``i`` to actor ``i % N``, in order), returning every transition and the episodes' returns. The transitions then go
through the replay buffer, the step counters and the callback here, entry after entry in the order of the
sequential (one env) evaluation, so a seeded run is reproducible, and on an env whose resets do not draw from its
generator it trains the same model as in-process evaluation. EvoTorch's GymNE evaluates its population on Ray
actors the same way. A part of ``CEMTD3``.
"""

import copy
import dataclasses
import importlib.util
import os
import sys
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.td3.policies import Actor
from torch.nn.utils import vector_to_parameters

from sb3_cem.population import SATURATION_MARGIN, PopulationResult


def ray_available() -> bool:
    """:return: whether Ray is installed (the ``ray`` extra)"""
    return importlib.util.find_spec("ray") is not None


def check_rollout_workers(rollout_workers: int, learner_updates: str) -> None:
    """
    :param rollout_workers: 0 (in-process evaluation) or the number of Ray actors
    :param learner_updates: the learner's schedule: ``"online"`` trains during the rollouts, which remote rollouts
        cannot follow
    :raises ValueError: naming the value and what is allowed
    """
    if isinstance(rollout_workers, bool) or not isinstance(rollout_workers, int | np.integer) or rollout_workers < 0:
        raise ValueError(f"rollout_workers must be an integer >= 0, got {rollout_workers!r}")
    if rollout_workers and learner_updates == "online":
        raise ValueError(
            "rollout_workers > 0 needs learner_updates='generation': an online learner acts with the weights it "
            "learns during the rollouts, which run elsewhere"
        )
    if rollout_workers and not ray_available():
        raise ValueError(f"rollout_workers={rollout_workers} needs Ray: pip install -e '.[ray]'")


class RolloutWorker:
    """
    One env and one actor on a Ray worker (created through ``ray.remote``).

    :param env_spec: the training env's spec, without the wrappers added to it (Monitor is added here, as SB3 does)
    :param actor: an actor of the model's architecture (its parameters are replaced for every entry)
    :param seed: the env's seed (its first reset)
    """

    def __init__(self, env_spec: gym.envs.registration.EnvSpec, actor: Actor, seed: int | None):
        from stable_baselines3.common.monitor import Monitor
        from stable_baselines3.common.vec_env import DummyVecEnv

        th.set_num_threads(1)
        self.env = DummyVecEnv([lambda: Monitor(gym.make(env_spec))])
        self.env.seed(seed)
        self.actor = actor
        self.actor.set_training_mode(False)
        self.actor.requires_grad_(False)
        self.observation: np.ndarray | None = None

    def run(
        self, parameters: np.ndarray, n_episodes: int, noise_std: float, noise_seed: int, step_limit: int
    ) -> dict[str, Any]:
        """
        Run one entry: ``n_episodes`` episodes of the actor with these parameters, the env carrying on from where
        the last entry left it (as the one env of the sequential evaluation does).

        :param parameters: the actor's flat parameters
        :param n_episodes: episodes to run
        :param noise_std: std of Gaussian noise on the actions (the policy's [-1, 1] scale, then clipped); 0: none
        :param noise_seed: the noise generator's seed
        :param step_limit: an episode this long without ending stops the entry (reported, not raised here)
        :return: per step: observations, actions in [-1, 1], next observations, rewards, dones, infos; and
            ``overlong``, the length of the episode that hit ``step_limit`` (0 when none did)
        """
        vector_to_parameters(th.tensor(parameters, dtype=th.float32), self.actor.parameters())
        if self.observation is None:
            self.observation = self.env.reset()
        rng = np.random.default_rng(noise_seed) if noise_std > 0 else None
        space = self.env.action_space
        steps: dict[str, list] = {key: [] for key in ("observations", "actions", "new_observations", "rewards", "dones")}
        infos: list[list[dict]] = []
        episodes = episode_steps = 0
        while episodes < n_episodes:
            with th.no_grad():
                action = self.actor(th.as_tensor(self.observation)).numpy().reshape((1, *space.shape))
            if rng is not None:
                action = np.clip(action + rng.normal(0.0, noise_std, action.shape), -1.0, 1.0)
            # SB3's unscale_action: the policy's [-1, 1] onto the box
            new_observation, rewards, dones, step_infos = self.env.step(
                space.low + (0.5 * (action + 1.0) * (space.high - space.low))
            )
            for key, value in zip(steps, (self.observation, action, new_observation, rewards, dones), strict=True):
                steps[key].append(value)
            infos.append(step_infos)
            self.observation = new_observation
            episode_steps += 1
            if dones[0]:
                episodes += 1
                episode_steps = 0
            elif episode_steps >= step_limit:
                break
        return {**{key: np.array(values) for key, values in steps.items()}, "infos": infos, "overlong": episode_steps}


def worker_env_spec(env: Any) -> gym.envs.registration.EnvSpec:
    """
    :param env: the training VecEnv
    :return: its first env's spec without the wrappers added after ``gym.make`` (SB3's Monitor among them)
    :raises ValueError: when the env has no spec of a registered id (a Ray worker could not make it)
    """
    spec = env.get_attr("spec", indices=[0])[0]
    if spec is None or spec.id not in gym.registry:
        raise ValueError(
            "rollout_workers > 0 needs an env made from a registered Gymnasium id (the Ray workers make their own "
            f"from its spec), got an env with spec {spec!r}"
        )
    return dataclasses.replace(spec, additional_wrappers=())


class RemoteRollouts:
    """
    The Ray path of ``CEMTD3``'s population evaluation (a mixin: it works on the algorithm's env, actor, replay
    buffer, step counters and callback, as ``PopulationEvaluation`` does).
    """

    def _rollout_worker_handles(self) -> list[Any]:
        """
        :return: the Ray actors, created on first use (connecting to Ray, or starting a local instance, when
            ``ray.init`` was not called); their envs are seeded ``seed + index``
        """
        if self._workers:
            return self._workers
        import ray

        if self._vec_normalize_env is not None:
            raise ValueError("rollout_workers > 0 does not support VecNormalize (the workers' envs are not normalised)")
        spec = worker_env_spec(self.env)  # before starting Ray: an env the workers cannot make is refused at once
        if not ray.is_initialized():
            # the workers import what this process can (the env's package, a test's module)
            ray.init(runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join(path for path in sys.path if path)}})
        worker = ray.remote(num_cpus=1)(RolloutWorker)
        self._workers = [
            worker.remote(spec, copy.deepcopy(self.actor), None if self.seed is None else self.seed + index)
            for index in range(self.rollout_workers)
        ]
        return self._workers

    def _evaluate_population_remotely(
        self, population: np.ndarray, callback: BaseCallback, noise: np.ndarray | None = None
    ) -> PopulationResult:
        """
        ``_evaluate_population`` on the Ray actors: every entry's transitions are stored and counted, and the
        callback sees each, entry after entry.

        :param population: float32 array ``(pop_size, n_params)``
        :param callback: callback called at every env step (after the step ran remotely)
        :param noise: per individual, the std of the Gaussian noise on its actions (each entry's from a seed drawn
            from the model's rollout generator); None: no noise
        :return: fitness (mean episode return), episode lengths and action saturation per individual
        """
        import ray

        assert self.replay_buffer is not None
        workers = self._rollout_worker_handles()
        stds = np.zeros(len(population)) if noise is None else np.asarray(noise, dtype=np.float64)
        seeds = [int(self._rollout_rng.integers(2**63)) if std > 0 else 0 for std in stds]
        futures = [
            workers[index % len(workers)].run.remote(
                population[index], self.n_eval_episodes, float(stds[index]), seeds[index], self.episode_step_limit
            )
            for index in range(len(population))
        ]
        fitness = np.zeros(len(population))
        steps_of = np.zeros(len(population), dtype=np.int64)
        saturated_of = np.zeros(len(population), dtype=np.int64)
        individual_steps = 0
        for individual, future in enumerate(futures):
            rollout = ray.get(future)
            if rollout["overlong"]:
                self._check_episode_length(np.array([rollout["overlong"]]), [individual])
            returns, running = [], 0.0
            for step in range(len(rollout["rewards"])):
                self._last_obs = rollout["observations"][step]
                buffer_actions = rollout["actions"][step]
                new_obs, rewards, dones = (rollout[key][step] for key in ("new_observations", "rewards", "dones"))
                infos = rollout["infos"][step]
                self.num_timesteps += 1
                individual_steps += 1
                callback.update_locals(locals())
                if not callback.on_step():
                    ray.wait(futures, num_returns=len(futures))  # the workers' envs end where they would anyway
                    nan = np.full(len(population), np.nan)
                    return PopulationResult(nan, individual_steps, nan, nan, completed=False)
                self._update_info_buffer(infos, dones)
                self._store_transition(self.replay_buffer, buffer_actions, new_obs, rewards, dones, infos)
                self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
                self._on_rollout_step()
                running += float(rewards[0])
                if dones[0]:
                    self._episode_num += 1
                    returns.append(running)
                    running = 0.0
            fitness[individual] = np.mean(returns)
            steps_of[individual] = len(rollout["rewards"])
            saturated_of[individual] = int(np.sum(np.abs(rollout["actions"]) >= 1.0 - SATURATION_MARGIN))
        action_components = steps_of * int(np.prod(self.action_space.shape))
        return PopulationResult(fitness, individual_steps, steps_of / self.n_eval_episodes, saturated_of / action_components)
