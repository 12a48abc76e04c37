import copy
import io
import pathlib
import random
from collections.abc import Iterable
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs, Schedule
from stable_baselines3.common.utils import get_parameters_by_name, polyak_update
from stable_baselines3.td3.policies import Actor, CnnPolicy, MlpPolicy, MultiInputPolicy, TD3Policy
from torch.nn import functional as F
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from sb3_cem.atomic_save import check_zip_archive, save_atomically
from sb3_cem.batched import (
    BATCHED_DTYPES,
    BatchedGradientPhase,
    MinibatchStream,
    batched_actor_layout,
    fast_optimizer_kwargs,
    stack_losses,
)
from sb3_cem.precision import MATMUL_PRECISIONS, float32_matmul_precision, flush_denormals
from sb3_cem.sep_cem import SepCEM, check_cem_arguments, check_integer

SelfCEMTD3 = TypeVar("SelfCEMTD3", bound="CEMTD3")

GRADIENT_BUDGETS = ("reference", "paper")
GRADIENT_SCHEDULES = ("sequential", "batched")


def check_cem_rl_arguments(
    pop_size: int,
    n_grad: int,
    sigma_init: float,
    damp: float,
    damp_limit: float,
    batch_size: int,
    buffer_size: int,
    learning_starts: int,
    tau: float,
    gamma: float,
    policy_delay: int,
    target_policy_noise: float,
    target_noise_clip: float,
    n_eval_episodes: int,
    gradient_budget: str,
    gradient_schedule: str = "sequential",
    update_dtype: str = "float32",
    matmul_precision: str = "highest",
    flush_denormal: bool = True,
) -> None:
    """
    Validate the constructor arguments of the CEM-RL algorithms (SB3 accepts several of them silently).
    Their meaning is documented in ``CEMTD3``.

    :param pop_size: >= 2
    :param n_grad: in [0, pop_size]
    :param sigma_init: > 0
    :param damp: >= 0
    :param damp_limit: >= 0
    :param batch_size: >= 1
    :param buffer_size: >= 1
    :param learning_starts: >= 0
    :param tau: in (0, 1]
    :param gamma: in [0, 1]
    :param policy_delay: >= 1
    :param target_policy_noise: >= 0
    :param target_noise_clip: >= 0
    :param n_eval_episodes: >= 1
    :param gradient_budget: one of ``GRADIENT_BUDGETS``
    :param gradient_schedule: one of ``GRADIENT_SCHEDULES``
    :param update_dtype: one of ``BATCHED_DTYPES``; other than float32 only with the batched schedule
    :param matmul_precision: one of ``MATMUL_PRECISIONS``
    :param flush_denormal: a bool
    :raises ValueError: naming the first argument outside its allowed range
    """
    check_cem_arguments(pop_size, sigma_init, damp, damp_limit)
    check_integer("n_grad", n_grad, minimum=0, maximum=pop_size)
    check_integer("batch_size", batch_size, minimum=1)
    check_integer("buffer_size", buffer_size, minimum=1)
    if not learning_starts >= 0:  # a float such as rl-zoo's `!!float 1e4` works in SB3's comparisons
        raise ValueError(f"learning_starts must be >= 0, got {learning_starts}")
    if not 0 < tau <= 1:
        raise ValueError(f"tau must be in (0, 1], got {tau}")
    if not 0 <= gamma <= 1:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    check_integer("policy_delay", policy_delay, minimum=1)
    if not target_policy_noise >= 0:
        raise ValueError(f"target_policy_noise must be >= 0, got {target_policy_noise}")
    if not target_noise_clip >= 0:
        raise ValueError(f"target_noise_clip must be >= 0, got {target_noise_clip}")
    check_integer("n_eval_episodes", n_eval_episodes, minimum=1)
    if gradient_budget not in GRADIENT_BUDGETS:
        raise ValueError(f"gradient_budget must be one of {GRADIENT_BUDGETS}, got {gradient_budget!r}")
    if gradient_schedule not in GRADIENT_SCHEDULES:
        raise ValueError(f"gradient_schedule must be one of {GRADIENT_SCHEDULES}, got {gradient_schedule!r}")
    if update_dtype not in BATCHED_DTYPES:
        raise ValueError(f"update_dtype must be one of {tuple(BATCHED_DTYPES)}, got {update_dtype!r}")
    if update_dtype != "float32" and gradient_schedule != "batched":
        raise ValueError(f"update_dtype={update_dtype!r} needs gradient_schedule='batched', got {gradient_schedule!r}")
    if matmul_precision not in MATMUL_PRECISIONS:
        raise ValueError(f"matmul_precision must be one of {MATMUL_PRECISIONS}, got {matmul_precision!r}")
    if not isinstance(flush_denormal, bool | np.bool_):
        raise ValueError(f"flush_denormal must be True or False, got {flush_denormal!r}")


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


class CEMTD3(OffPolicyAlgorithm):
    """
    CEM-TD3: the cross-entropy method combined with TD3 (CEM-RL).

    Paper: Pourchot & Sigaud, "CEM-RL: Combining evolutionary and gradient-based methods for policy search",
    ICLR 2019, https://arxiv.org/abs/1810.01222
    Original implementation: https://github.com/apourchot/CEM-RL (``es_grad.py``)

    Each generation samples ``pop_size`` actors from a ``SepCEM`` distribution over the actor's parameters.
    Once more than ``learning_starts`` steps were collected, each of the first ``n_grad`` actors is loaded
    into a working actor and its target, gets a fresh Adam optimizer, then the one shared critic is
    trained against it and the actor itself is trained on ``-Q1``; the result replaces the sample. Every
    actor is then run for ``n_eval_episodes`` episodes without action noise, all transitions go into the
    replay buffer, fitness is the mean episode return and the distribution is updated from it.

    ``self.actor`` (and therefore ``predict()``, ``EvalCallback`` and ``self.policy.save()``) is the CEM
    mean actor, what CEM-RL reports; the best individual seen so far is kept in ``best_individual`` and is
    available through ``best_policy()`` and ``predict(..., use_best_individual=True)``.

    The defaults reproduce the reference code run with ``--use_td3``: two critics with clipped double-Q,
    target policy smoothing (0.2, clipped at 0.5), no policy delay (the reference parses ``policy_freq``
    but never uses it), the soft target update after every critic and every actor step, and the
    "reference" gradient budget. One difference: hidden layers use SB3's ReLU (set ``activation_fn`` in
    ``policy_kwargs`` for anything else).

    ``num_timesteps`` counts the env steps of population rollouts; a generation is never cut short, so
    ``learn(total_timesteps)`` may overshoot by up to one generation. A generation interrupted by a
    callback is dropped (the next ``learn`` starts a new one; its transitions stay in the buffer).

    With several envs the individuals are evaluated in parallel, one per env; an env with no individual
    left to evaluate keeps stepping with the mean actor (those transitions are stored and counted, not
    scored) until the generation ends, and is then reset. With an MLP actor the envs' actions come from one
    forward of the assigned actors' stacked weights per step (``sb3_cem.batched``), not one forward per env.

    ``save()`` also stores the states of torch's, numpy's and Python's global random generators and ``load()``
    restores them, so that ``learn(A); save; load; learn(B)`` repeats ``learn(A + B)`` bitwise when the env's
    resets do not draw from the env's own generator (which SB3 reseeds on load and which is not saved).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, ...)
    :param env: The environment to learn from (if registered in Gym, can be str); needs a bounded Box action space
    :param learning_rate: learning rate for adam optimizer, the same for the critic and the actors,
        it can be a function of the current progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
        (before that, generations are evaluated and told to the CEM without gradient steps, as in the reference)
    :param batch_size: Minibatch size for each gradient update
    :param tau: the soft update coefficient ("Polyak update", between 0 and 1)
    :param gamma: the discount factor
    :param pop_size: number of actors per generation
    :param n_grad: number of actors per generation improved by gradient steps (the first ``n_grad`` samples)
    :param sigma_init: initial variance (not standard deviation) of the search distribution
    :param damp: initial damping, the variance added to the search distribution after each update
    :param damp_limit: value the damping decays towards (``damp <- 0.95 damp + 0.05 damp_limit``)
    :param elitism: whether the best actor of the previous generation replaces the last sample
    :param divide_cov_by_parents: whether to keep the reference code's extra ``1 / parents`` factor in the
        covariance update (see ``SepCEM``)
    :param n_eval_episodes: episodes per actor and generation; fitness is their mean return
    :param gradient_budget: gradient steps per improved actor, from ``steps``, the env steps the
        individuals of the previous generation took: ``"reference"`` (as the code) ``steps // n_grad``
        critic updates, then ``steps`` actor updates; ``"paper"`` (as Algorithm 1 of the paper)
        ``2 * steps // n_grad`` critic updates, then as many actor updates
    :param gradient_schedule: how the ``n_grad`` actors are trained. ``"sequential"`` is the reference's
        (``es_grad.py``): for each actor in turn, its critic updates then its actor updates. ``"batched"``
        (``sb3_cem.batched``; EvoRL's scheme) does the same critic updates in the same order (actor ``i``'s
        block of updates, its target actions from actor ``i``), then trains all ``n_grad`` actors at once, as
        stacked weights, each on its own minibatches and with its own fresh Adam. The one difference: every
        actor ascends the critic as it is after all ``n_grad`` critic blocks, where in the reference actor
        ``i`` sees it after ``i + 1`` blocks. With ``n_grad=1`` both do the same arithmetic. The batched
        schedule needs an MLP policy (``MlpPolicy``, Linear layers and element-wise activations).
    :param update_dtype: ``"float32"``, or ``"bfloat16"`` for the network arithmetic of the batched
        schedule's updates (matmuls and activations in bf16; the critics' output layer, master weights, losses,
        Adam state and soft updates in float32)
    :param matmul_precision: ``torch.set_float32_matmul_precision`` in effect during the gradient steps (and
        restored after them), with either schedule. ``"highest"`` (default) is plain float32; on a CPU with
        bf16 support, ``"medium"`` lets oneDNN compute the float32 matmuls in bf16 (inputs rounded to bf16,
        float32 accumulation and outputs), so weights, activations and Adam stay float32 without any cast in
        Python
    :param flush_denormal: whether subnormal floats are flushed to zero during the gradient steps
        (``torch.set_flush_denormal``; restored after them). CEM-RL gives every improved actor a fresh Adam
        for ``steps`` updates: the first moments of weights whose gradient has become exactly zero (units
        whose ReLU died) decay geometrically and spend their last ~150 updates as subnormals, which this CPU
        handles slowly in every Adam step (see README, "Training speed"). Flushing changes only values below
        ~1.2e-38, whose contribution to an update is far below float32 resolution. It acts on the calling
        thread only: with more than one torch thread, the other threads' share of an op is not flushed.
        ``False`` leaves torch's setting as it is
    :param policy_delay: TD3's delayed policy updates, adapted to CEM-RL's separate critic and actor phases:
        each improved actor gets ``1 / policy_delay`` of the actor updates its budget gives
    :param target_policy_noise: Standard deviation of Gaussian noise added to target policy
        (smoothing noise); 0 disables it
    :param target_noise_clip: Limit for absolute value of target policy smoothing noise.
    :param replay_buffer_class: Replay buffer class to use. If ``None``, it will be automatically selected.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer
        at a cost of more complexity.
        See https://github.com/DLR-RM/stable-baselines3/issues/37#issuecomment-637501195
    :param n_steps: When n_step > 1, uses n-step return (with the NStepReplayBuffer) when updating the Q-value network.
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported mean episode length and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
    :param verbose: Verbosity level: 0 for no output, 1 for info messages (such as device or wrappers used), 2 for
        debug messages
    :param seed: Seed for the pseudo random generators (SB3's, and the CEM's own generator)
    :param device: Device (cpu, cuda, ...) on which the code should be run.
        Setting it to auto, the code will be run on the GPU if possible.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: TD3Policy
    actor: Actor
    actor_target: Actor
    critic: ContinuousCritic
    critic_target: ContinuousCritic
    cem: SepCEM | None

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
        policy_delay: int = 1,
        target_policy_noise: float = 0.2,
        target_noise_clip: float = 0.5,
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
    ):
        check_cem_rl_arguments(
            pop_size=pop_size,
            n_grad=n_grad,
            sigma_init=sigma_init,
            damp=damp,
            damp_limit=damp_limit,
            batch_size=batch_size,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            tau=tau,
            gamma=gamma,
            policy_delay=policy_delay,
            target_policy_noise=target_policy_noise,
            target_noise_clip=target_noise_clip,
            n_eval_episodes=n_eval_episodes,
            gradient_budget=gradient_budget,
            gradient_schedule=gradient_schedule,
            update_dtype=update_dtype,
            matmul_precision=matmul_precision,
            flush_denormal=flush_denormal,
        )
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            # Rollouts are driven by generations, not by train_freq / gradient_steps.
            train_freq=1,
            gradient_steps=1,
            action_noise=None,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=(spaces.Box,),
            support_multi_env=True,
        )

        self.pop_size = pop_size
        self.n_grad = n_grad
        self.sigma_init = sigma_init
        self.damp = damp
        self.damp_limit = damp_limit
        self.elitism = elitism
        self.divide_cov_by_parents = divide_cov_by_parents
        self.n_eval_episodes = n_eval_episodes
        self.gradient_budget = gradient_budget
        self.gradient_schedule = gradient_schedule
        self.update_dtype = update_dtype
        self.matmul_precision = matmul_precision
        self.flush_denormal = bool(flush_denormal)
        self.policy_delay = policy_delay
        self.target_policy_noise = target_policy_noise
        self.target_noise_clip = target_noise_clip

        # Learning state that must survive save/load: created here, kept by _setup_model once set.
        self.cem = None
        self.best_individual: np.ndarray | None = None
        self.best_fitness = -np.inf
        self._last_generation_steps = 0
        self._n_critic_updates = 0
        self._n_actor_updates = 0
        self._needs_env_reset = False
        # Set only while saving: the global random generators' states (see save() and load()).
        self._global_rng_state: dict[str, Any] | None = None

        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        self._create_aliases()
        # Running mean and running var
        self.actor_batch_norm_stats = get_parameters_by_name(self.actor, ["running_"])
        self.critic_batch_norm_stats = get_parameters_by_name(self.critic, ["running_"])
        self.actor_batch_norm_stats_target = get_parameters_by_name(self.actor_target, ["running_"])
        self.critic_batch_norm_stats_target = get_parameters_by_name(self.critic_target, ["running_"])
        # The individual under gradient steps; self.actor_target serves as its target network.
        self._rl_actor = self.policy.make_actor()
        self._rl_actor_batch_norm_stats = get_parameters_by_name(self._rl_actor, ["running_"])
        self._batched_phase: BatchedGradientPhase | None = None
        if self.gradient_schedule == "batched":
            self._batched_phase = BatchedGradientPhase(
                self.actor,
                self.critic,
                self.critic_target,
                gamma=self.gamma,
                tau=self.tau,
                target_policy_noise=self.target_policy_noise,
                target_noise_clip=self.target_noise_clip,
                dtype=BATCHED_DTYPES[self.update_dtype],
            )
            # The same optimizer with a fused step, when that is available (load() restores its state).
            self.critic.optimizer = self.policy.optimizer_class(
                self.critic.parameters(),
                lr=self.lr_schedule(1),
                **fast_optimizer_kwargs(self.policy.optimizer_class, self.policy.optimizer_kwargs),
            )
        # One evaluation actor per env, created on demand (n_envs can change with set_env()).
        self._eval_actors: list[Actor] = []
        # With several envs and an MLP actor, one batched forward per step drives all envs: the assigned
        # individuals' weights stacked, one row per env (sb3_cem.batched); None otherwise.
        self._rollout_layout = batched_actor_layout(self.actor, self.critic, self.observation_space)
        self._rollout_weights: th.Tensor | None = None
        self._best_policy: TD3Policy | None = None
        self.policy.set_training_mode(False)
        # load() calls _setup_model() after restoring the saved attributes: the CEM state restored
        # from the file must not be replaced by a fresh distribution (REFERENCE.md section 3).
        if self.cem is None:
            self.cem = self._make_cem()
        elif self.cem.n_params != self._n_actor_params():
            raise ValueError(f"The saved CEM has {self.cem.n_params} parameters, the actor has {self._n_actor_params()}")
        self._set_actor_parameters(self.actor, self.cem.mean)

    def _create_aliases(self) -> None:
        self.actor = self.policy.actor
        self.actor_target = self.policy.actor_target
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target

    def _make_cem(self) -> SepCEM:
        """
        :return: the search distribution, centred on the freshly initialised actor (as in the reference)
        """
        return SepCEM(
            mean=parameters_to_vector(self.actor.parameters()).detach().cpu().numpy(),
            sigma_init=self.sigma_init,
            pop_size=self.pop_size,
            damp=self.damp,
            damp_limit=self.damp_limit,
            elitism=self.elitism,
            antithetic=True,
            divide_cov_by_parents=self.divide_cov_by_parents,
            seed=self.seed,
        )

    def _n_actor_params(self) -> int:
        """:return: number of parameters of the actor (the dimension of the CEM search space)"""
        return sum(parameter.numel() for parameter in self.actor.parameters())

    def _set_actor_parameters(self, actor: Actor, flat_parameters: np.ndarray) -> None:
        """
        :param actor: actor to overwrite
        :param flat_parameters: flat parameter vector, in ``actor.parameters()`` order
        """
        with th.no_grad():
            vector = th.as_tensor(np.asarray(flat_parameters, dtype=np.float32), device=self.device)
            vector_to_parameters(vector, actor.parameters())

    @staticmethod
    def _get_actor_parameters(actor: Actor) -> np.ndarray:
        """
        :param actor: actor to read
        :return: its flat float32 parameter vector
        """
        return parameters_to_vector(actor.parameters()).detach().cpu().numpy().astype(np.float32)

    # ------------------------------------------------------------------ one generation

    def _run_generation(self, callback: BaseCallback, log_interval: int) -> bool:
        """
        Ask, improve ``n_grad`` actors by gradient steps, evaluate everyone, tell.

        :param callback: callback called at every env step
        :param log_interval: dump the logs every ``log_interval`` generations
        :return: False when the callback asked to stop training
        """
        assert self.cem is not None
        generation = self.cem.generation
        population = self.cem.ask().astype(np.float32)
        self._check_finite(population, generation, "a sampled population member")

        gradient_stats: dict[str, Any] = {}
        if self.num_timesteps > self.learning_starts and self.n_grad > 0:
            gradient_stats = self._improve_by_gradient(population)
            self._check_finite(population, generation, "a population member after gradient steps")

        callback.on_rollout_start()
        fitness, steps, continue_training = self._evaluate_population(population, callback)
        callback.on_rollout_end()
        if not continue_training:
            return False
        self._check_finite(fitness, generation, "a fitness value")

        self._last_generation_steps = steps
        self.cem.tell(population, fitness)
        self._check_finite(self.cem.mean, generation, "the CEM mean")
        self._set_actor_parameters(self.actor, self.cem.mean)
        self._update_best_individual(population, fitness)
        self._record_generation(fitness, gradient_stats)
        if self.cem.generation % log_interval == 0:
            self.dump_logs()  # SB3's: time and episode statistics, then everything recorded
        return True

    @staticmethod
    def _check_finite(values: np.ndarray, generation: int, what: str) -> None:
        """
        :param values: array to check
        :param generation: current generation, named in the error
        :param what: what ``values`` is, named in the error
        :raises FloatingPointError: naming the generation when ``values`` holds a NaN or an infinity
        """
        if not np.all(np.isfinite(values)):
            raise FloatingPointError(f"CEM-RL generation {generation}: {what} is not finite (NaN or inf)")

    def _update_best_individual(self, population: np.ndarray, fitness: np.ndarray) -> None:
        """
        Keep the best individual ever evaluated (by its fitness in its own generation).

        :param population: the generation's individuals, as evaluated
        :param fitness: their fitness
        """
        best = int(np.argmax(fitness))
        if fitness[best] > self.best_fitness:
            self.best_fitness = float(fitness[best])
            self.best_individual = population[best].copy()
            self._best_policy = None

    # ------------------------------------------------------------------ gradient steps

    def _gradient_steps_per_actor(self, steps: int) -> tuple[int, int]:
        """
        :param steps: env steps the individuals of the previous generation took
        :return: critic updates and actor updates for each improved actor
        """
        if self.gradient_budget == "reference":
            # es_grad.py: actor_steps // n_grad critic steps, then actor_steps actor steps.
            n_critic, n_actor = steps // self.n_grad, steps
        else:
            # Algorithm 1 of the paper: 2 * actor_steps // n_grad of each.
            n_critic = n_actor = 2 * steps // self.n_grad
        return n_critic, n_actor // self.policy_delay

    def _improve_by_gradient(self, population: np.ndarray) -> dict[str, Any]:
        """
        Train the shared critic and the first ``n_grad`` members of ``population`` (modified in place).

        :param population: float32 array ``(pop_size, n_params)``
        :return: losses and update counts for logging
        """
        n_critic, n_actor = self._gradient_steps_per_actor(self._last_generation_steps)
        if self.replay_buffer is None or self.replay_buffer.size() == 0:
            return {}
        self.policy.set_training_mode(True)
        self._rl_actor.set_training_mode(True)
        self._update_learning_rate([self.critic.optimizer])
        critic_losses: list[float] = []
        actor_losses: list[float] = []
        with float32_matmul_precision(self.matmul_precision), flush_denormals(self.flush_denormal):
            if self._batched_phase is not None:
                critic_losses, actor_losses = self._improve_together(population, n_critic, n_actor)
            for index in range(self.n_grad if self._batched_phase is None else 0):
                population[index] = self._train_individual(population[index], n_critic, n_actor, critic_losses, actor_losses)
        self.policy.set_training_mode(False)
        self._rl_actor.set_training_mode(False)
        return {
            "critic_losses": critic_losses,
            "actor_losses": actor_losses,
            "critic_updates": len(critic_losses),
            "actor_updates": len(actor_losses),
        }

    def _improve_together(self, population: np.ndarray, n_critic: int, n_actor: int) -> tuple[list[float], list[float]]:
        """
        The batched schedule: the critic updates of every improved individual (in the reference's order,
        each individual's target actions from its own parameters), then all their actor updates at once.

        :param population: float32 array ``(pop_size, n_params)``, its first ``n_grad`` rows modified in place
        :param n_critic: critic updates per improved individual
        :param n_actor: actor updates per improved individual
        :return: critic losses and actor losses (per individual and update)
        """
        assert self._batched_phase is not None and self.replay_buffer is not None
        phase = self._batched_phase
        individuals = th.as_tensor(population[: self.n_grad], device=self.device)
        stream = MinibatchStream(self.replay_buffer, self.batch_size, self._vec_normalize_env)
        critic_losses: list[th.Tensor] = []
        for index in range(self.n_grad):
            remaining = (self.n_grad - index) * n_critic
            critic_losses += phase.train_critic(individuals[index], n_critic, stream, remaining)
        stream = MinibatchStream(self.replay_buffer, self.batch_size, self._vec_normalize_env, observations_only=True)
        trained, actor_losses = phase.train_actors(
            individuals,
            n_actor,
            stream,
            self.policy.optimizer_class,
            lr=self.lr_schedule(self._current_progress_remaining),
            **fast_optimizer_kwargs(self.policy.optimizer_class, self.policy.optimizer_kwargs),
        )
        population[: self.n_grad] = trained.cpu().numpy()
        self._n_critic_updates += len(critic_losses)
        self._n_actor_updates += n_actor * self.n_grad
        return stack_losses(critic_losses), stack_losses(actor_losses)

    def _train_individual(
        self,
        parameters: np.ndarray,
        n_critic: int,
        n_actor: int,
        critic_losses: list[float],
        actor_losses: list[float],
    ) -> np.ndarray:
        """
        Load one individual into the working actor and its target, train critic then actor, return it.

        :param parameters: flat parameters of the individual
        :param n_critic: critic updates
        :param n_actor: actor updates
        :param critic_losses: list the critic losses are appended to
        :param actor_losses: list the actor losses are appended to
        :return: the improved flat parameters
        """
        self._set_actor_parameters(self._rl_actor, parameters)
        self.actor_target.load_state_dict(self._rl_actor.state_dict())
        # A fresh Adam per individual: moments must not carry over from the previous one (es_grad.py).
        optimizer = self.policy.optimizer_class(
            self._rl_actor.parameters(),
            lr=self.lr_schedule(self._current_progress_remaining),
            **self.policy.optimizer_kwargs,
        )
        for _ in range(n_critic):
            critic_losses.append(self._critic_update())
        for _ in range(n_actor):
            actor_losses.append(self._actor_update(optimizer))
        return self._get_actor_parameters(self._rl_actor)

    def _critic_update(self) -> float:
        """
        One TD3 critic step on the shared critic; the target action comes from the current individual's target.

        :return: the critic loss
        """
        assert self.replay_buffer is not None
        replay_data = self.replay_buffer.sample(self.batch_size, env=self._vec_normalize_env)
        # For n-step replay, discount factor is gamma**n_steps (when no early termination)
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        with th.no_grad():
            next_actions = self.actor_target(replay_data.next_observations)
            if self.target_policy_noise > 0:
                noise = th.randn_like(next_actions) * self.target_policy_noise
                noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
                next_actions = (next_actions + noise).clamp(-1, 1)
            # Clipped double-Q: min over the critic targets (a single one for CEM-DDPG).
            next_q_values = th.cat(self.critic_target(replay_data.next_observations, next_actions), dim=1)
            next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
            target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values

        current_q_values = self.critic(replay_data.observations, replay_data.actions)
        critic_loss = sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
        assert isinstance(critic_loss, th.Tensor)
        self.critic.optimizer.zero_grad()
        critic_loss.backward()
        self.critic.optimizer.step()

        # The reference soft-updates the critic target after every critic step.
        polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
        polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
        self._n_critic_updates += 1
        return critic_loss.item()

    def _actor_update(self, optimizer: th.optim.Optimizer) -> float:
        """
        One deterministic policy-gradient step of the working actor on ``-Q1``.

        :param optimizer: the individual's own optimizer
        :return: the actor loss
        """
        assert self.replay_buffer is not None
        replay_data = self.replay_buffer.sample(self.batch_size, env=self._vec_normalize_env)
        actor_loss = -self.critic.q1_forward(replay_data.observations, self._rl_actor(replay_data.observations)).mean()
        optimizer.zero_grad()
        actor_loss.backward()
        optimizer.step()

        polyak_update(self._rl_actor.parameters(), self.actor_target.parameters(), self.tau)
        polyak_update(self._rl_actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)
        self._n_actor_updates += 1
        return actor_loss.item()

    # ------------------------------------------------------------------ population rollouts

    def _evaluation_actors(self, n_envs: int) -> list[Actor]:
        """
        :param n_envs: number of envs evaluated in parallel
        :return: one evaluation actor per env (eval mode, never trained)
        """
        while len(self._eval_actors) < n_envs:
            # Its random initial weights are overwritten: don't draw them from the global generator, whose
            # stream must not depend on when this happens (a loaded model creates them later).
            with th.random.fork_rng(devices=[]):
                actor = self.policy.make_actor()
            actor.set_training_mode(False)
            actor.requires_grad_(False)
            self._eval_actors.append(actor)
        return self._eval_actors[:n_envs]

    @staticmethod
    def _select_env(observation: PyTorchObs, index: int) -> PyTorchObs:
        """
        :param observation: batched observation of all envs (a tensor or a dict of tensors)
        :param index: env index
        :return: the observation of env ``index``, keeping the batch dimension
        """
        if isinstance(observation, dict):
            return {key: value[index : index + 1] for key, value in observation.items()}
        return observation[index : index + 1]

    def _population_actions(self, assignment: list[int | None]) -> np.ndarray:
        """
        Deterministic, noise-free actions, each env driven by the individual assigned to it.

        :param assignment: individual per env, ``None`` for an env driven by the mean actor
        :return: actions scaled to [-1, 1] (what the replay buffer stores), shape ``(n_envs, action_dim)``
        """
        observation, _ = self.policy.obs_to_tensor(self._last_obs)  # type: ignore[arg-type]
        if self._rollout_weights is not None and self._rollout_layout is not None:
            with th.no_grad():
                weights = self._rollout_layout.unflatten(self._rollout_weights)
                actions = self._rollout_layout.stacked_forward(weights, observation.float().unsqueeze(1))  # type: ignore[union-attr]
            return actions.cpu().numpy().reshape((len(assignment), *self.action_space.shape))
        actors = self._evaluation_actors(len(assignment))
        with th.no_grad():
            actions = [
                (self.actor if individual is None else actors[env_index])(self._select_env(observation, env_index))
                for env_index, individual in enumerate(assignment)
            ]
        return th.cat(actions).cpu().numpy().reshape((len(assignment), *self.action_space.shape))

    def _assign(self, assignment: list[int | None], env_index: int, queue: list[int], population: np.ndarray) -> None:
        """
        Give env ``env_index`` the next individual of ``queue`` (or ``None`` when the queue is empty).

        :param assignment: individual per env, updated in place
        :param env_index: the env to assign
        :param queue: individuals not evaluated yet, consumed from the front
        :param population: all individuals' flat parameters
        """
        individual = queue.pop(0) if queue else None
        assignment[env_index] = individual
        if self._rollout_layout is not None and len(assignment) > 1:
            if self._rollout_weights is None or len(self._rollout_weights) != len(assignment):
                self._rollout_weights = th.zeros((len(assignment), self._rollout_layout.n_params), device=self.device)
            # An env without an individual is driven by the mean actor.
            with th.no_grad():
                self._rollout_weights[env_index] = (
                    th.as_tensor(population[individual], device=self.device)
                    if individual is not None
                    else parameters_to_vector(self.actor.parameters())
                )
        elif individual is not None:
            self._set_actor_parameters(self._evaluation_actors(len(assignment))[env_index], population[individual])

    def _reset_env(self) -> None:
        """
        Start every env at a fresh episode, so that each individual is scored on whole episodes.
        """
        assert self.env is not None
        self._last_obs = self.env.reset()  # type: ignore[assignment]
        self._last_episode_starts = np.ones((self.env.num_envs,), dtype=bool)
        if self._vec_normalize_env is not None:
            self._last_original_obs = self._vec_normalize_env.get_original_obs()
        self._needs_env_reset = False

    def _evaluate_population(self, population: np.ndarray, callback: BaseCallback) -> tuple[np.ndarray, int, bool]:
        """
        Run every individual for ``n_eval_episodes`` episodes, one individual per env at a time.

        All transitions are stored in the replay buffer; the callback sees every env step.

        :param population: float32 array ``(pop_size, n_params)``
        :param callback: callback called at every env step
        :return: fitness (mean episode return) per individual, env steps taken by individuals,
            and False when the callback stopped training (fitness is then incomplete)
        """
        assert self.env is not None and self.replay_buffer is not None
        env = self.env
        if self._needs_env_reset:
            self._reset_env()
        queue = list(range(len(population)))
        assignment: list[int | None] = [None] * env.num_envs
        for env_index in range(env.num_envs):
            self._assign(assignment, env_index, queue, population)
        episode_returns: list[list[float]] = [[] for _ in population]
        running_returns = np.zeros(env.num_envs)
        individual_steps = 0

        while any(individual is not None for individual in assignment):
            buffer_actions = self._population_actions(assignment)
            actions = self.policy.unscale_action(buffer_actions)
            new_obs, rewards, dones, infos = env.step(actions)
            self.num_timesteps += env.num_envs
            individual_steps += sum(individual is not None for individual in assignment)
            # Envs driven by the mean actor are mid-episode unless they just finished one.
            self._needs_env_reset = True

            # Give access to local variables
            callback.update_locals(locals())
            # Only stop training if return value is False, not when it is None.
            if not callback.on_step():
                return np.full(len(population), np.nan), individual_steps, False

            self._update_info_buffer(infos, dones)
            # Fitness uses the env's own reward, also under VecNormalize.
            raw_rewards = self._vec_normalize_env.get_original_reward() if self._vec_normalize_env is not None else rewards
            self._store_transition(self.replay_buffer, buffer_actions, new_obs, rewards, dones, infos)
            self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
            running_returns += raw_rewards
            for env_index in np.flatnonzero(dones):
                self._episode_num += 1
                individual = assignment[env_index]
                if individual is not None:
                    episode_returns[individual].append(float(running_returns[env_index]))
                    if len(episode_returns[individual]) == self.n_eval_episodes:
                        self._assign(assignment, env_index, queue, population)
                running_returns[env_index] = 0.0

        # With one env the last individual ends on an episode boundary: no reset needed.
        self._needs_env_reset = env.num_envs > 1 and not bool(np.all(dones))
        fitness = np.array([np.mean(returns) for returns in episode_returns])
        return fitness, individual_steps, True

    # ------------------------------------------------------------------ logging

    def _record_generation(self, fitness: np.ndarray, gradient_stats: dict[str, Any]) -> None:
        """
        Record the statistics of the generation just told to the CEM.

        :param fitness: the generation's fitness values
        :param gradient_stats: what ``_improve_by_gradient`` returned (empty without gradient steps)
        """
        assert self.cem is not None
        elite_fitness = np.sort(fitness)[::-1][: self.cem.parents]
        std = self.cem.std
        self.logger.record("cem/generation", self.cem.generation, exclude="tensorboard")
        self.logger.record("cem/fitness_best", float(np.max(fitness)))
        self.logger.record("cem/fitness_mean", float(np.mean(fitness)))
        self.logger.record("cem/fitness_worst", float(np.min(fitness)))
        self.logger.record("cem/fitness_elite_mean", float(np.mean(elite_fitness)))
        if gradient_stats:
            self.logger.record("cem/gradient_elites", gradient_elite_count(fitness, self.cem.parents, self.n_grad))
        self.logger.record("cem/best_individual_fitness", self.best_fitness)
        self.logger.record("cem/std_mean", float(np.mean(std)))
        self.logger.record("cem/std_min", float(np.min(std)))
        self.logger.record("cem/std_max", float(np.max(std)))
        self.logger.record("cem/damp", self.cem.damp)
        self.logger.record("train/critic_updates", gradient_stats.get("critic_updates", 0))
        self.logger.record("train/actor_updates", gradient_stats.get("actor_updates", 0))
        self.logger.record("train/n_updates", self._n_critic_updates + self._n_actor_updates, exclude="tensorboard")
        if gradient_stats.get("critic_losses"):
            self.logger.record("train/critic_loss", float(np.mean(gradient_stats["critic_losses"])))
        if gradient_stats.get("actor_losses"):
            self.logger.record("train/actor_loss", float(np.mean(gradient_stats["actor_losses"])))
        self.logger.record("train/learning_rate", self.lr_schedule(self._current_progress_remaining))

    # ------------------------------------------------------------------ SB3 API

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """
        Not used: CEM-RL trains inside each generation (see ``learn``).

        :param gradient_steps: unused
        :param batch_size: unused
        """
        raise NotImplementedError("CEM-RL does its gradient steps inside learn(), generation by generation")

    def learn(
        self: SelfCEMTD3,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "CEMTD3",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfCEMTD3:
        """
        Run generations until ``total_timesteps`` env steps were collected (the last generation is completed).

        :param total_timesteps: The total number of samples (env steps) to train on
        :param callback: callback(s) called at every step with state of the algorithm.
        :param log_interval: dump the logs every ``log_interval`` generations
        :param tb_log_name: the name of the run for TensorBoard logging
        :param reset_num_timesteps: whether or not to reset the current timestep number (used in logging)
        :param progress_bar: Display a progress bar using tqdm and rich.
        :return: the trained model.
        """
        if log_interval < 1:
            raise ValueError(f"log_interval must be >= 1 (generations), got {log_interval}")
        env_will_reset = reset_num_timesteps or self._last_obs is None
        total_timesteps, callback = self._setup_learn(
            total_timesteps,
            callback,
            reset_num_timesteps,
            tb_log_name,
            progress_bar,
        )
        if env_will_reset:
            self._needs_env_reset = False

        callback.on_training_start(locals(), globals())

        assert self.env is not None, "You must set the environment before calling learn()"

        while self.num_timesteps < total_timesteps:
            if not self._run_generation(callback, log_interval):
                break

        callback.on_training_end()

        return self

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        use_best_individual: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        Get the CEM mean actor's action (or the best individual's) from an observation.

        :param observation: the input observation
        :param state: unused (no recurrent policy)
        :param episode_start: unused (no recurrent policy)
        :param deterministic: unused, the actors are deterministic
        :param use_best_individual: act with the best individual seen instead of the CEM mean
        :return: the model's action and the next hidden state (None)
        """
        policy = self.best_policy() if use_best_individual else self.policy
        return policy.predict(observation, state, episode_start, deterministic)

    def best_policy(self) -> TD3Policy:
        """
        A copy of the policy whose actor is the best individual seen so far (it can be saved with ``.save()``).

        :return: the policy, in eval mode
        """
        if self.best_individual is None:
            raise ValueError("No individual has been evaluated yet: call learn() before asking for the best one")
        if self._best_policy is None:
            best_policy = copy.deepcopy(self.policy)
            self._set_actor_parameters(best_policy.actor, self.best_individual)
            best_policy.actor_target.load_state_dict(best_policy.actor.state_dict())
            best_policy.set_training_mode(False)
            self._best_policy = best_policy
        return self._best_policy

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """
        Save all the attributes of the object and the model parameters in a zip-file, atomically:
        the archive is written next to ``path`` and renamed over it, so a crash never breaks the old file.

        :param path: path to the file where the rl agent should be saved
        :param exclude: name of parameters that should be excluded in addition to the default ones
        :param include: name of parameters that might be excluded but should be included anyway
        """
        # The process-wide generators (replay sampling, target noise, ...) travel with the model, so that a
        # resumed run continues the random streams of an uninterrupted one (load() reseeds them otherwise).
        self._global_rng_state = self._get_global_rng_state()
        try:
            save_atomically(lambda target: super(CEMTD3, self).save(target, exclude=exclude, include=include), path)
        finally:
            self._global_rng_state = None

    @staticmethod
    def _get_global_rng_state() -> dict[str, Any]:
        """:return: the states of torch's, numpy's and Python's global random generators"""
        return {
            "torch": th.get_rng_state().numpy().copy(),
            "numpy": np.random.get_state(),
            "python": random.getstate(),
        }

    @staticmethod
    def _set_global_rng_state(state: dict[str, Any]) -> None:
        """:param state: what ``_get_global_rng_state`` returned"""
        th.set_rng_state(th.from_numpy(np.asarray(state["torch"], dtype=np.uint8).copy()))
        np.random.set_state(state["numpy"])
        random.setstate(state["python"])

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfCEMTD3],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs,
    ) -> SelfCEMTD3:
        """
        Load the model from a zip-file, checking first that the archive is complete.

        The global random generators of torch, numpy and Python are set to the states they had when the file
        was saved (SB3 reseeds them here with the model's seed), so that ``learn`` continues their streams.
        The env's own generator is not saved: a resumed run reproduces an uninterrupted one bitwise only
        when the env's ``reset`` does not depend on it (load resets the env).

        :param path: path to the file (or a file-like) where to load the agent from
        :param env: the new environment to run the loaded model on
        :param device: Device on which the code should run.
        :param custom_objects: Dictionary of objects to replace upon loading.
        :param print_system_info: Whether to print system info from the saved model
        :param force_reset: Force call to ``reset()`` before training
        :param kwargs: extra arguments to change the model when loading
        :raises ValueError: naming the file when it is truncated or corrupt
        :return: new model instance with loaded parameters
        """
        check_zip_archive(path)
        model = super().load(
            path,
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )
        # SB3's load() reseeds the global generators with the model's seed (in _setup_model); put back the
        # states they had when the file was saved instead (files from older versions have none).
        if model._global_rng_state is not None:
            model._set_global_rng_state(model._global_rng_state)
            model._global_rng_state = None
        return model

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "actor",
            "critic",
            "actor_target",
            "critic_target",
            "actor_batch_norm_stats",
            "critic_batch_norm_stats",
            "actor_batch_norm_stats_target",
            "critic_batch_norm_stats_target",
            "_rl_actor",
            "_rl_actor_batch_norm_stats",
            "_batched_phase",
            "_eval_actors",
            "_rollout_layout",
            "_rollout_weights",
            "_best_policy",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        # The CEM (mean, covariance, damp, elite, generation, its RNG) and best_individual are plain
        # attributes and travel in the archive's data; the policy holds the mean actor and the critic.
        state_dicts = ["policy", "critic.optimizer"]
        return state_dicts, []
