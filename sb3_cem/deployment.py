"""
Which actor a CEM-RL model deploys: the one behind ``predict()``, ``EvalCallback`` and ``policy.save()``.

The reference deploys the CEM mean. In our screening (benchmarks/README.md, "What makes CEM-TD3 learn") the
persistent learner often walks where the mean only stands, so ``deploy="mean_or_learner"`` deploys the better of
the two by training fitness, as ERL deploys its champion (Khadka & Tumer 2018): selection from data the training
collected anyway, not from test episodes. The learner's fitness is its population entry's; for the mean's, every
gradient generation also runs the CEM mean as an extra entry (scored like the individuals, stored and counted, not
told to the CEM: it is not a sample of the distribution).

``deploy="mean_or_latest_learner"`` makes the same choice but deploys the learner as it is when the generation
ends: with ``learner_updates="online"`` it has trained on every env step of the generation since it was evaluated
(a generation of the learner's own exploration is thousands of steps, in which the learner improves most early on;
TD3 deploys its latest actor too). With block updates the two are the same actor.

``deploy="latest_learner"`` deploys the learner as it is at every gradient generation's end, whatever the fitness
says. The choice above compares one short, noisy fitness of each (one episode, or H steps with the critic's
bootstrap): in 12 tests of the improved preset and its noise variant at 100k and 200k steps it deployed the CEM
mean 5 times, each time scoring 6-44% less than the learner would have, and the learner 7 times, once where the
mean scored 6% more, all on the training terrain (benchmarks/README.md, "Which actor to deploy"). On unseen
rough ground the mean did better in 3 of the 5 runs tested, so it is an option. The mean is
still run in every gradient generation, so that the logs still compare the two and the training is exactly that of
``"mean_or_latest_learner"``: only the deployed actor differs.

``deploy="mean_and_learner"`` deploys both: ``predict()`` acts with the average of the CEM mean's and the learner's
deterministic actions (:mod:`sb3_cem.action_average`), the learner as it is when ``predict()`` is called, as TD3
deploys its latest actor. On the unseen rough ground that average scored more than either actor alone in 4 of the 5
runs of the improved preset at 300k steps, and it is that preset's deployment (benchmarks/README.md, "The CEM mean
and the learner together"). Its training is that of ``"mean_or_latest_learner"`` (the mean is run in every
gradient generation, for the logs); ``self.actor``, and so ``policy.save()``, stays the CEM mean.

``learner_migration=True`` goes one step further, ERL's migration (the RL actor copied into the population) made
for a distribution: when the learner beats the mean, the CEM mean moves onto the learner (its variance kept), so
that the next generations search around it. A part of ``CEMTD3``.
"""

import copy

import numpy as np
from stable_baselines3.td3.policies import TD3Policy

from sb3_cem.action_average import ActionAverage

DEPLOY_CHOICES = ("mean", "mean_or_learner", "mean_or_latest_learner", "latest_learner", "mean_and_learner")
#: the choices that deploy, after each gradient generation, the learner when its fitness beats the mean's
CHOOSING_DEPLOYS = ("mean_or_learner", "mean_or_latest_learner")


def check_deploy(deploy: str, rl_learner: bool, learner_migration: bool = False) -> None:
    """
    :param deploy: one of ``DEPLOY_CHOICES``
    :param rl_learner: whether the model keeps a persistent learner (the choices other than ``"mean"`` need one)
    :param learner_migration: a bool; True needs ``rl_learner``
    :raises ValueError: naming the value and what is allowed
    """
    if deploy not in DEPLOY_CHOICES:
        raise ValueError(f"deploy must be one of {DEPLOY_CHOICES}, got {deploy!r}")
    if deploy != "mean" and not rl_learner:
        raise ValueError(f"deploy={deploy!r} needs rl_learner=True (there is no learner to deploy)")
    if not isinstance(learner_migration, bool | np.bool_):
        raise ValueError(f"learner_migration must be True or False, got {learner_migration!r}")
    if learner_migration and not rl_learner:
        raise ValueError("learner_migration=True needs rl_learner=True (there is no learner to migrate)")


class DeployedActor:
    """
    The deployment choice of ``CEMTD3`` (a mixin: it works on the algorithm's actor, CEM and logger).
    """

    def _evaluates_mean(self, gradient_generation: bool) -> bool:
        """
        :param gradient_generation: whether the generation has gradient steps (and so the learner in its population)
        :return: whether this generation runs the CEM mean as an extra entry, to compare it with the learner
        """
        return (self.deploy != "mean" or self.learner_migration) and gradient_generation

    def _compare_mean_and_learner(self, learner_parameters: np.ndarray, learner_fitness: float, mean_fitness: float) -> None:
        """
        When the learner's fitness is higher than the mean's of the same generation: with ``learner_migration``,
        move the CEM mean (just updated by ``tell``) onto the learner as it was evaluated; with
        ``deploy="mean_or_learner"``, put that learner in place of the mean actor, with
        ``"mean_or_latest_learner"`` the learner as it is now. Otherwise the actor stays the
        CEM mean. With ``"latest_learner"`` the learner as it is now, in any case; with ``"mean_and_learner"`` the
        CEM mean (``predict()`` adds the learner).

        :param learner_parameters: the learner's flat parameters, as evaluated this generation
        :param learner_fitness: its fitness
        :param mean_fitness: the fitness of the CEM mean the generation was sampled from
        """
        learner_wins = learner_fitness > mean_fitness
        if learner_wins and self.learner_migration:
            self.cem.mean = learner_parameters.astype(np.float64)
            self._set_actor_parameters(self.actor, self.cem.mean)
        if learner_wins and self.deploy == "mean_or_learner":
            self._set_actor_parameters(self.actor, learner_parameters)
        if (learner_wins and self.deploy == "mean_or_latest_learner") or self.deploy == "latest_learner":
            self._set_actor_parameters(self.actor, self._learner_parameters())
        self.deployed_learner = self.deploy == "latest_learner" or bool(
            learner_wins and (self.deploy in CHOOSING_DEPLOYS or self.learner_migration)
        )
        self.logger.record("cem/mean_fitness", float(mean_fitness))
        if self.deploy in (*CHOOSING_DEPLOYS, "latest_learner"):
            self.logger.record("cem/deployed_learner", int(self.deployed_learner))
        if self.learner_migration:
            self.logger.record("cem/learner_migrated", int(learner_wins))

    def mean_policy(self) -> TD3Policy:
        """
        A copy of the policy whose actor is the CEM mean (what ``deploy="mean"`` acts with), to evaluate or save it
        whatever is deployed.

        :return: the policy, in eval mode
        """
        return self._policy_with_actor(self.cem.mean.astype(np.float32))

    def deployed_policy(self) -> TD3Policy | ActionAverage:
        """
        :return: what ``predict()`` acts with: the policy, whose actor is the deployed one, or with
            ``deploy="mean_and_learner"`` the average of the policy (the CEM mean) and the learner as it is now
        """
        if self.deploy != "mean_and_learner":
            return self.policy
        acting = self._learner_acting_policy
        if acting is None or acting.actor is not self.learner_actor:
            # a copy of the policy around the learner's own module (not a copy of it): it acts with the learner's
            # latest weights without being rebuilt after every update
            acting = copy.deepcopy(self.policy)
            acting.actor = self.learner_actor
            self._learner_acting_policy = acting
        return ActionAverage([self.policy, acting])

    def mean_and_learner_policy(self) -> ActionAverage:
        """
        The CEM mean and the persistent learner acting together: the average of their deterministic actions
        (:mod:`sb3_cem.action_average`), to evaluate whatever is deployed.

        :return: the policy
        :raises ValueError: for a model without a learner
        """
        return ActionAverage([self.mean_policy(), self.learner_policy()])
