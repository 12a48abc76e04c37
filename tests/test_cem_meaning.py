"""
CEM-RL's bookkeeping checked against its meaning: each fitness told to the CEM is the return of the solution
told with it (replayed here by hand), and after ``learn()`` the model acts with the CEM's mean.
"""

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from tiny_cem import (
    ALGOS,
    GENERATION_STEPS,
    TINY,
    actor_from,
    env_action,
    fixed_reset_pendulum,
    make_model,
    one_torch_thread,  # noqa: F401  (autouse fixture)
    replayed_return,
)

from sb3_cem import CEMTD3


def spy_on_cem(model, monkeypatch) -> tuple[list[np.ndarray], list[tuple[np.ndarray, np.ndarray]]]:
    """:return: lists that fill with each population asked, and each (population, fitness) told"""
    asked, told = [], []
    original_ask, original_tell = model.cem.ask, model.cem.tell

    def ask():
        population = original_ask()
        asked.append(population.astype(np.float32))
        return population

    def tell(solutions, fitness):
        told.append((np.array(solutions, copy=True), np.array(fitness, copy=True)))
        return original_tell(solutions, fitness)

    monkeypatch.setattr(model.cem, "ask", ask)
    monkeypatch.setattr(model.cem, "tell", tell)
    return asked, told


CASES = {
    "CEMTD3": (CEMTD3, 1, {}),
    "CEMDDPG": (ALGOS[1], 1, {}),
    "CEMTD3-2-envs": (CEMTD3, 2, {}),  # the batched rollout: one forward of the stacked individuals per step
    "CEMTD3-learner": (CEMTD3, 1, dict(rl_learner=True, learner_episodes=1)),  # noisy exploration is not fitness
    # a learner trained during the rollouts: only its exploration follows its weights, the individuals keep theirs
    "CEMTD3-online-learner": (CEMTD3, 1, dict(rl_learner=True, learner_episodes=1, learner_updates="online")),
}


@pytest.mark.parametrize("case", list(CASES))
def test_each_fitness_told_is_the_return_of_the_solution_told_with_it(case, monkeypatch):
    algo, n_envs, kwargs = CASES[case]
    env = make_vec_env(fixed_reset_pendulum, n_envs=n_envs) if n_envs > 1 else fixed_reset_pendulum()
    model = make_model(algo, env=env, **kwargs)
    asked, told = spy_on_cem(model, monkeypatch)
    model.learn(3 * GENERATION_STEPS)
    assert len(told) == model.cem.generation >= 3
    improved = [
        not np.array_equal(population[i], sample[i])
        for (population, _), sample in zip(told, asked, strict=True)
        for i in range(TINY["n_grad"])
    ]
    assert sum(improved) >= 2 * TINY["n_grad"], "the gradient generations' improved individuals are among those told"
    for generation, (population, fitness) in enumerate(told):
        replayed = [replayed_return(model, solution) for solution in population]
        np.testing.assert_allclose(fitness, replayed, rtol=1e-5, err_msg=f"generation {generation}")
    # the best individual is the solution told with the best fitness
    all_fitness = np.concatenate([fitness for _, fitness in told])
    all_solutions = np.concatenate([population for population, _ in told])
    assert model.best_fitness == all_fitness.max()
    np.testing.assert_array_equal(model.best_individual, all_solutions[np.argmax(all_fitness)])


@pytest.mark.parametrize("algo", ALGOS)
def test_after_learn_predict_is_the_action_of_an_actor_built_from_the_cem_mean(algo):
    model = make_model(algo)
    initial_mean = model.cem.mean.copy()
    model.learn(3 * GENERATION_STEPS)
    assert np.abs(model.cem.mean - initial_mean).max() > 1e-3  # the mean moved: an actor left behind would show
    observations = np.random.default_rng(0).uniform(-1.0, 1.0, size=(16, 3)).astype(np.float32)
    expected = env_action(actor_from(model, model.cem.mean), observations, model.action_space)
    action, _ = model.predict(observations, deterministic=True)
    np.testing.assert_allclose(action, expected, rtol=1e-6, atol=1e-6)
    best = env_action(actor_from(model, model.best_individual), observations, model.action_space)
    np.testing.assert_allclose(model.predict(observations, use_best_individual=True)[0], best, rtol=1e-6, atol=1e-6)
