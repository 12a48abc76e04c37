"""
Separable cross-entropy method (sep-CEM), the evolutionary half of CEM-RL.

A diagonal Gaussian search distribution over a flat parameter vector, as in the CEM-RL reference code
(Pourchot & Sigaud, ICLR 2019, https://arxiv.org/abs/1810.01222, github.com/apourchot/CEM-RL, ``ES.py``).
It knows nothing about neural networks or environments: ``ask()`` returns candidate vectors, ``tell()``
takes their fitness (higher is better) and moves the distribution.
"""

import numbers
from typing import Any

import numpy as np


def check_integer(name: str, value: Any, minimum: int, maximum: int | None = None) -> None:
    """
    Check that an argument counting something is an integer (``numpy`` integers too, ``bool`` not) in a range.

    :param name: the argument's name, for the error message
    :param value: the argument
    :param minimum: smallest allowed value
    :param maximum: largest allowed value, or None for no upper bound
    :raises ValueError: naming the argument, its value and the allowed range
    """
    allowed = f"an integer >= {minimum}" if maximum is None else f"an integer in [{minimum}, {maximum}]"
    is_integer = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if not is_integer or value < minimum or (maximum is not None and value > maximum):
        raise ValueError(f"{name} must be {allowed}, got {value!r}")


def check_cem_arguments(pop_size: int, sigma_init: float, damp: float, damp_limit: float) -> None:
    """
    Validate the search-distribution settings shared by ``SepCEM`` and the CEM-RL algorithms.

    :param pop_size: number of candidates per generation, at least 2
    :param sigma_init: initial variance of every coordinate, > 0
    :param damp: initial damping (variance added to every coordinate), >= 0
    :param damp_limit: value the damping decays towards, >= 0
    :raises ValueError: naming the first argument outside its allowed range
    """
    check_integer("pop_size", pop_size, minimum=2)
    if not sigma_init > 0:
        raise ValueError(f"sigma_init must be > 0 (it is a variance), got {sigma_init}")
    if not damp >= 0:
        raise ValueError(f"damp must be >= 0, got {damp}")
    if not damp_limit >= 0:
        raise ValueError(f"damp_limit must be >= 0, got {damp_limit}")


class SepCEM:
    """
    Separable (diagonal covariance) cross-entropy method, following the CEM-RL reference code.

    - ``ask()``: ``mean + eps * sqrt(cov)``; with antithetic sampling and an even population, the second
      half of ``eps`` is the negation of the first half, so candidates ``i`` and ``i + pop_size // 2`` are
      mirror images about the mean. With elitism the last candidate is replaced by the previous best.
    - ``tell()``: the best ``parents`` candidates (the elites) get weights ``log((parents + 1) / i)``,
      ``i = 1..parents``, normalised to sum to one. ``damp <- damp_decay * damp + (1 - damp_decay) * damp_limit``
      (applied first, as in the reference), ``mean <- weights @ elites`` and
      ``cov <- scale * weights @ (elites - old_mean) ** 2 + damp``.

    The reference code uses ``scale = 1 / parents`` on top of the normalised weights, which shrinks the
    covariance by a further factor ``parents`` every generation (``divide_cov_by_parents=True``, the
    default, reproduces that). ``divide_cov_by_parents=False`` gives the textbook CEM estimate
    (``scale = 1``), the weighted variance of the elites around the old mean.

    :param mean: initial mean of the distribution (flat parameter vector); copied as float64
    :param sigma_init: initial variance of every coordinate (a variance, not a standard deviation:
        the default 1e-3 is a standard deviation of about 0.032)
    :param pop_size: number of candidates returned by ``ask()``
    :param damp: initial damping, the variance added to every coordinate after each update
    :param damp_limit: value the damping decays towards
    :param damp_decay: decay factor of the damping per ``tell()`` (0.95 in the reference code)
    :param parents: number of elites used by ``tell()``; ``None`` means ``pop_size // 2``
    :param elitism: whether the last candidate of each ``ask()`` is the best candidate of the previous ``tell()``
    :param antithetic: whether to use antithetic (mirrored) sampling when ``pop_size`` is even
    :param divide_cov_by_parents: whether to scale the covariance estimate by the reference code's
        extra ``1 / parents`` factor (see above)
    :param seed: seed of the distribution's own ``numpy.random.Generator`` (``None``: fresh entropy)
    """

    def __init__(
        self,
        mean: np.ndarray,
        sigma_init: float = 1e-3,
        pop_size: int = 10,
        damp: float = 1e-3,
        damp_limit: float = 1e-5,
        damp_decay: float = 0.95,
        parents: int | None = None,
        elitism: bool = False,
        antithetic: bool = True,
        divide_cov_by_parents: bool = True,
        seed: int | None = None,
    ):
        check_cem_arguments(pop_size, sigma_init, damp, damp_limit)
        if not 0 <= damp_decay <= 1:
            raise ValueError(f"damp_decay must be in [0, 1], got {damp_decay}")
        parents = pop_size // 2 if parents is None else parents
        if not 1 <= parents <= pop_size:
            raise ValueError(f"parents must be in [1, pop_size={pop_size}], got {parents}")
        mean = np.array(mean, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(mean)):
            raise ValueError("The initial mean of SepCEM must be finite")

        self.pop_size = pop_size
        self.parents = parents
        self.damp_limit = damp_limit
        self.damp_decay = damp_decay
        self.elitism = elitism
        self.antithetic = antithetic
        self.divide_cov_by_parents = divide_cov_by_parents
        self.weights = self._elite_weights(parents)

        self.mean = mean
        self.cov = np.full_like(mean, sigma_init)
        self.damp = float(damp)
        self.elite = mean.copy()
        self.elite_fitness = -np.inf
        self.generation = 0
        self.rng = np.random.default_rng(seed)

    @staticmethod
    def _elite_weights(parents: int) -> np.ndarray:
        """
        Log-rank weights of the reference code: ``log((parents + 1) / i)`` for ``i = 1..parents``, normalised.

        :param parents: number of elites
        :return: weights, best elite first, summing to one
        """
        weights = np.log((parents + 1) / np.arange(1, parents + 1))
        return weights / weights.sum()

    @property
    def n_params(self) -> int:
        """Dimension of the search space."""
        return self.mean.shape[0]

    @property
    def std(self) -> np.ndarray:
        """Standard deviation of every coordinate (square root of the diagonal covariance)."""
        return np.sqrt(self.cov)

    def ask(self) -> np.ndarray:
        """
        Sample a population.

        :return: array of shape ``(pop_size, n_params)``, dtype float64, one candidate per row
        """
        if self.antithetic and self.pop_size % 2 == 0:
            half = self.rng.standard_normal((self.pop_size // 2, self.n_params))
            epsilon = np.concatenate([half, -half])
        else:
            epsilon = self.rng.standard_normal((self.pop_size, self.n_params))
        population = self.mean + epsilon * self.std
        if self.elitism:
            population[-1] = self.elite
        return population

    def tell(self, solutions: np.ndarray, fitness: np.ndarray) -> None:
        """
        Update the distribution from evaluated candidates.

        :param solutions: candidates, shape ``(n, n_params)`` with ``n >= parents``; they may differ from
            what ``ask()`` returned (CEM-RL improves some of them by gradient steps first)
        :param fitness: one score per candidate, higher is better
        :raises ValueError: when shapes do not match or a solution or fitness is not finite
        """
        solutions = np.asarray(solutions, dtype=np.float64)
        fitness = np.asarray(fitness, dtype=np.float64).reshape(-1)
        self._check_tell_inputs(solutions, fitness)

        # Stable sort on -fitness: best first, ties keep the population order.
        order = np.argsort(-fitness, kind="stable")
        elites = solutions[order[: self.parents]]
        old_mean = self.mean

        # The reference decays damp before using it in the new covariance.
        self.damp = self.damp_decay * self.damp + (1 - self.damp_decay) * self.damp_limit
        self.mean = self.weights @ elites
        deviations = elites - old_mean
        scale = 1.0 / self.parents if self.divide_cov_by_parents else 1.0
        self.cov = scale * (self.weights @ (deviations * deviations)) + self.damp

        self.elite = solutions[order[0]].copy()
        self.elite_fitness = float(fitness[order[0]])
        self.generation += 1

    def _check_tell_inputs(self, solutions: np.ndarray, fitness: np.ndarray) -> None:
        """
        :param solutions: candidates given to ``tell()``
        :param fitness: their scores
        :raises ValueError: on a shape mismatch or a non-finite value
        """
        if solutions.ndim != 2 or solutions.shape[1] != self.n_params:
            raise ValueError(f"solutions must have shape (n, {self.n_params}), got {solutions.shape}")
        if solutions.shape[0] != fitness.shape[0]:
            raise ValueError(f"Got {solutions.shape[0]} solutions but {fitness.shape[0]} fitness values")
        if solutions.shape[0] < self.parents:
            raise ValueError(f"tell() needs at least parents={self.parents} solutions, got {solutions.shape[0]}")
        if not np.all(np.isfinite(solutions)):
            raise ValueError(f"A solution given to SepCEM.tell() at generation {self.generation} is not finite")
        if not np.all(np.isfinite(fitness)):
            raise ValueError(f"A fitness value given to SepCEM.tell() at generation {self.generation} is not finite")

    def state_dict(self) -> dict[str, Any]:
        """
        Everything that changes while the distribution learns, as plain Python and numpy objects.

        :return: copies of mean, cov, damp, elite, elite_fitness, generation and the RNG state
        """
        return {
            "mean": self.mean.copy(),
            "cov": self.cov.copy(),
            "damp": self.damp,
            "elite": self.elite.copy(),
            "elite_fitness": self.elite_fitness,
            "generation": self.generation,
            "rng_state": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """
        Restore what ``state_dict()`` returned (the settings given to the constructor are not part of it).

        :param state: a dictionary from ``state_dict()``
        """
        mean = np.array(state["mean"], dtype=np.float64)
        if mean.shape != (self.n_params,):
            raise ValueError(f"State has {mean.shape} parameters, this SepCEM has ({self.n_params},)")
        self.mean = mean
        self.cov = np.array(state["cov"], dtype=np.float64)
        self.damp = float(state["damp"])
        self.elite = np.array(state["elite"], dtype=np.float64)
        self.elite_fitness = float(state["elite_fitness"])
        self.generation = int(state["generation"])
        self.rng.bit_generator.state = state["rng_state"]
