from typing import Any, TypeVar

import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.td3.policies import TD3Policy

from sb3_cem.cem_td3 import CEMTD3

SelfCEMDDPG = TypeVar("SelfCEMDDPG", bound="CEMDDPG")


class CEMDDPG(CEMTD3):
    """
    CEM-DDPG: the cross-entropy method combined with DDPG (CEM-RL without TD3's tricks).

    Paper: Pourchot & Sigaud, "CEM-RL: Combining evolutionary and gradient-based methods for policy search",
    ICLR 2019, https://arxiv.org/abs/1810.01222
    Original implementation: https://github.com/apourchot/CEM-RL (``es_grad.py`` without ``--use_td3``)

    Note: as SB3 treats DDPG as a special case of TD3, CEM-DDPG is CEM-TD3 with one critic, no target
    policy smoothing and no policy delay. Everything else (population, gradient budget, saving) is
    documented in ``CEMTD3``.

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, ...)
    :param env: The environment to learn from (if registered in Gym, can be str); needs a bounded Box action space
    :param learning_rate: learning rate for adam optimizer, the same for the critic and the actors,
        it can be a function of the current progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: the soft update coefficient ("Polyak update", between 0 and 1)
    :param gamma: the discount factor
    :param pop_size: number of actors per generation
    :param n_grad: number of actors per generation improved by gradient steps
    :param sigma_init: initial variance (not standard deviation) of the search distribution
    :param damp: initial damping, the variance added to the search distribution after each update
    :param damp_limit: value the damping decays towards
    :param elitism: whether the best actor of the previous generation replaces the last sample
    :param divide_cov_by_parents: whether to keep the reference code's extra ``1 / parents`` covariance factor
    :param n_eval_episodes: episodes per actor and generation; fitness is their mean return
    :param gradient_budget: ``"reference"`` or ``"paper"``, see ``CEMTD3``
    :param gradient_schedule: ``"sequential"`` (the reference's) or ``"batched"``, see ``CEMTD3``
    :param update_dtype: ``"float32"`` or ``"bfloat16"`` (batched schedule only), see ``CEMTD3``
    :param matmul_precision: ``"highest"``, ``"high"`` or ``"medium"`` during the gradient steps, see ``CEMTD3``
    :param flush_denormal: whether subnormal floats are flushed to zero during the gradient steps, see ``CEMTD3``
    :param diagnostics: whether to record the per-generation diagnostics, see ``CEMTD3``
    :param warmup: ``"none"`` or ``"random"`` (uniformly random actions for ``learning_starts`` steps), see ``CEMTD3``
    :param gradient_phase: ``"blocks"`` (the reference's) or ``"interleaved"`` (TD3's), see ``CEMTD3``
    :param rl_learner: whether a persistent DDPG learner joins every gradient generation, see ``CEMTD3``
    :param learner_pull: the learner's pull towards the best individual, see ``CEMTD3``
    :param learner_episodes: the learner's noisy exploration entries per gradient generation, see ``CEMTD3``
    :param learner_steps: the least env steps of the learner's exploration per gradient generation, see ``CEMTD3``
    :param learner_noise: the noise std of those, see ``CEMTD3``
    :param learner_updates: ``"generation"`` (a block per generation) or ``"online"`` (per env step), see ``CEMTD3``
    :param deploy: the actor behind ``predict()``: ``"mean"``, ``"mean_or_learner"``, ``"mean_or_latest_learner"`` or
        ``"latest_learner"``, see ``CEMTD3``
    :param learner_migration: whether the CEM mean moves onto the learner when it beats the mean, see ``CEMTD3``
    :param rollout_noise: noise std on every individual's actions while it is scored, see ``CEMTD3``
    :param actor_learning_rate: the improved actors' and the learner's learning rate (None: ``learning_rate``)
    :param episode_step_limit: steps after which an individual's unfinished episode raises, see ``CEMTD3``
    :param rollout_workers: 0 (in-process), or the number of Ray actors that run the population, see ``CEMTD3``
    :param fitness_horizon: None (whole episodes), or the env steps of each scored rollout in the gradient
        generations, scored with the critic's value where it stops, see ``CEMTD3``
    :param replay_buffer_class: Replay buffer class to use. If ``None``, it will be automatically selected.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer
        at a cost of more complexity.
    :param n_steps: When n_step > 1, uses n-step return (with the NStepReplayBuffer) when updating the Q-value network.
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
    :param verbose: Verbosity level: 0 for no output, 1 for info messages (such as device or wrappers used), 2 for
        debug messages
    :param seed: Seed for the pseudo random generators (SB3's, and the CEM's own generator)
    :param device: Device (cpu, cuda, ...) on which the code should be run.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    :param train_freq: refused, see ``CEMTD3``
    :param gradient_steps: refused, see ``CEMTD3``
    :param action_noise: refused, see ``CEMTD3``
    """

    def __init__(
        self,
        policy: str | type[TD3Policy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,  # 1e6
        learning_starts: int = 10_000,
        batch_size: int = 100,
        tau: float = 0.005,
        gamma: float = 0.99,
        pop_size: int = 10,
        n_grad: int = 5,
        sigma_init: float = 1e-3,
        damp: float = 1e-3,
        damp_limit: float = 1e-5,
        elitism: bool = False,
        divide_cov_by_parents: bool = True,
        n_eval_episodes: int = 1,
        gradient_budget: str = "reference",
        gradient_schedule: str = "sequential",
        update_dtype: str = "float32",
        matmul_precision: str = "highest",
        flush_denormal: bool = True,
        diagnostics: bool = True,
        warmup: str = "none",
        gradient_phase: str = "blocks",
        rl_learner: bool = False,
        learner_pull: float = 0.0,
        learner_episodes: int = 0,
        learner_steps: int = 0,
        learner_noise: float = 0.1,
        learner_updates: str = "generation",
        deploy: str = "mean",
        learner_migration: bool = False,
        rollout_noise: float = 0.0,
        actor_learning_rate: float | None = None,
        episode_step_limit: int = 100_000,
        rollout_workers: int = 0,
        fitness_horizon: int | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        train_freq: Any = None,
        gradient_steps: Any = None,
        action_noise: Any = None,
    ):
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            pop_size=pop_size,
            n_grad=n_grad,
            sigma_init=sigma_init,
            damp=damp,
            damp_limit=damp_limit,
            elitism=elitism,
            divide_cov_by_parents=divide_cov_by_parents,
            n_eval_episodes=n_eval_episodes,
            gradient_budget=gradient_budget,
            gradient_schedule=gradient_schedule,
            update_dtype=update_dtype,
            matmul_precision=matmul_precision,
            flush_denormal=flush_denormal,
            diagnostics=diagnostics,
            warmup=warmup,
            gradient_phase=gradient_phase,
            rl_learner=rl_learner,
            learner_pull=learner_pull,
            learner_episodes=learner_episodes,
            learner_steps=learner_steps,
            learner_noise=learner_noise,
            learner_updates=learner_updates,
            deploy=deploy,
            learner_migration=learner_migration,
            rollout_noise=rollout_noise,
            actor_learning_rate=actor_learning_rate,
            episode_step_limit=episode_step_limit,
            rollout_workers=rollout_workers,
            fitness_horizon=fitness_horizon,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            # Use only one critic (on a copy: the caller's dict is left as it was)
            policy_kwargs={"n_critics": 1, **(policy_kwargs or {})},
            verbose=verbose,
            seed=seed,
            device=device,
            # Remove TD3's tricks to obtain DDPG: no policy delay, no target policy smoothing
            policy_delay=1,
            target_policy_noise=0.0,
            target_noise_clip=0.0,
            _init_setup_model=False,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
        )

        if _init_setup_model:
            self._setup_model()

    def learn(
        self: SelfCEMDDPG,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "CEMDDPG",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfCEMDDPG:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
