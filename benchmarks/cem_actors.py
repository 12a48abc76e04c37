"""
CEM-RL's actors tested alone, for the benchmarks' tables: its CEM mean and its persistent learner beside the actor
it deploys, and the one that ``sb3_cem.validated_deployment`` would deploy after validation episodes.
"""

from typing import Any

from sb3_cem import CEMTD3
from sb3_cem.validated_deployment import validation_env, validation_returns

#: The validation of a model with a learner: deterministic episodes per actor on the training env, and the reset seed
#: of the first, far from the test rollouts' (0..9): ``ValidatedDeployment``'s defaults.
VALIDATION_EPISODES, VALIDATION_SEED = 5, 1000


def other_actors(model: Any) -> dict[str, Any]:
    """
    :param model: a trained model
    :return: for CEM-RL, its CEM mean's policy (when it deploys something else) as ``"cem_mean"``, and when it has a
        learner, the learner's as ``"learner"`` and the average of the two's actions as ``"mean_and_learner"``
        (:mod:`sb3_cem.action_average`; also when it deploys that, so that runs deploying either have the same actors'
        rows in the tables); ``{}`` for the others
    """
    if not isinstance(model, CEMTD3):
        return {}
    policies = {}
    if model.deploy != "mean":
        policies["cem_mean"] = model.mean_policy()
    if model.learner_actor is not None:
        policies["learner"] = model.learner_policy()
        policies["mean_and_learner"] = model.mean_and_learner_policy()
    return policies


def validation(model: Any, env_id: str, env_kwargs: dict[str, Any]) -> dict[str, float] | None:
    """
    :param model: a trained model
    :param env_id: the training env
    :param env_kwargs: its constructor's keyword arguments
    :return: for a CEM-RL model with a learner, the validation returns of its CEM mean and its learner
        (:func:`sb3_cem.validated_deployment.validation_returns`, what ``ValidatedDeployment`` compares); None for
        the others
    """
    if getattr(model, "learner_actor", None) is None:
        return None
    env = validation_env(env_id, env_kwargs)
    try:
        return validation_returns(model, env, VALIDATION_EPISODES, VALIDATION_SEED)
    finally:
        env.close()


def validated_actor(returns: dict[str, float]) -> str:
    """
    :param returns: :func:`validation`'s output
    :return: the actor the validation chooses, ``"learner"`` when it scores more than the mean, else ``"cem_mean"``
    """
    return "learner" if returns["learner"] > returns["mean"] else "cem_mean"
