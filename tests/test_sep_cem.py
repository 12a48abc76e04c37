import numpy as np
import pytest

from sb3_cem import SepCEM

N_PARAMS = 10
# Shifted, ill-conditioned ellipsoid: axis scales span three orders of magnitude, optimum away from 0.
ELLIPSOID_SCALES = 10.0 ** np.linspace(0, 3, N_PARAMS)
ELLIPSOID_SHIFT = np.linspace(-2, 2, N_PARAMS)


def sphere(x: np.ndarray) -> float:
    return float(np.sum(x**2))


def shifted_ellipsoid(x: np.ndarray) -> float:
    return float(np.sum(ELLIPSOID_SCALES * (x - ELLIPSOID_SHIFT) ** 2))


def minimise(function, x0: np.ndarray, generations: int, **cem_kwargs) -> SepCEM:
    cem = SepCEM(x0, **cem_kwargs)
    for _ in range(generations):
        population = cem.ask()
        # SepCEM maximises fitness: minimise f by maximising -f.
        cem.tell(population, -np.array([function(x) for x in population]))
    return cem


@pytest.mark.parametrize("divide_cov_by_parents", [True, False])
def test_minimises_sphere(divide_cov_by_parents):
    x0 = np.full(N_PARAMS, 3.0)
    cem = minimise(
        sphere, x0, 200, sigma_init=1.0, pop_size=20, damp=1.0, damp_limit=1e-6,
        divide_cov_by_parents=divide_cov_by_parents, seed=0,
    )  # fmt: skip
    assert sphere(x0) == pytest.approx(90.0)
    assert sphere(cem.mean) < 1e-3


@pytest.mark.parametrize("divide_cov_by_parents", [True, False])
def test_minimises_shifted_ill_conditioned_ellipsoid(divide_cov_by_parents):
    x0 = np.zeros(N_PARAMS)
    cem = minimise(
        shifted_ellipsoid, x0, 300, sigma_init=1.0, pop_size=20, damp=1.0, damp_limit=1e-6,
        divide_cov_by_parents=divide_cov_by_parents, seed=0,
    )  # fmt: skip
    assert shifted_ellipsoid(x0) > 1000
    assert shifted_ellipsoid(cem.mean) < 1e-2
    np.testing.assert_allclose(cem.mean, ELLIPSOID_SHIFT, atol=0.05)


def test_antithetic_pairs_are_mirror_images_about_the_mean():
    mean = np.linspace(-1, 1, N_PARAMS)
    cem = SepCEM(mean, sigma_init=0.5, pop_size=8, seed=1)
    population = cem.ask()
    first, second = population[:4], population[4:]
    np.testing.assert_allclose(first - mean, -(second - mean), rtol=0, atol=1e-12)
    assert not np.allclose(first, second)


def test_odd_population_is_not_mirrored():
    mean = np.zeros(N_PARAMS)
    population = SepCEM(mean, sigma_init=0.5, pop_size=5, seed=1).ask()
    assert not np.allclose(population[:2], -population[2:4])


def test_damping_decays_geometrically_towards_its_limit():
    cem = SepCEM(np.zeros(3), damp=1e-3, damp_limit=1e-5, pop_size=4, seed=0)
    expected = 1e-3
    for _ in range(50):
        cem.tell(cem.ask(), np.arange(4.0))
        expected = 0.95 * expected + 0.05 * 1e-5
        assert cem.damp == pytest.approx(expected, rel=1e-12)
    assert 1e-5 < cem.damp < 1e-3


def test_tell_follows_the_reference_update_rule():
    old_mean = np.zeros(2)
    cem = SepCEM(old_mean, sigma_init=1.0, pop_size=4, damp=1e-3, damp_limit=1e-5, seed=0)
    solutions = np.array([[1.0, 0.0], [2.0, 2.0], [3.0, -1.0], [4.0, 4.0]])
    fitness = np.array([0.0, 3.0, 1.0, 2.0])  # best: row 1, then row 3
    cem.tell(solutions, fitness)

    weights = np.log(3 / np.array([1.0, 2.0]))
    weights /= weights.sum()
    elites = solutions[[1, 3]]
    damp = 0.95 * 1e-3 + 0.05 * 1e-5
    np.testing.assert_allclose(cem.mean, weights @ elites)
    np.testing.assert_allclose(cem.cov, 0.5 * weights @ (elites - old_mean) ** 2 + damp)
    np.testing.assert_array_equal(cem.elite, solutions[1])
    assert cem.elite_fitness == 3.0
    assert cem.generation == 1


def test_textbook_covariance_drops_the_extra_parents_factor():
    solutions = np.array([[1.0], [2.0], [3.0], [4.0]])
    fitness = np.arange(4.0)
    reference = SepCEM(np.zeros(1), pop_size=4, damp=0.0, damp_limit=0.0, seed=0)
    textbook = SepCEM(np.zeros(1), pop_size=4, damp=0.0, damp_limit=0.0, divide_cov_by_parents=False, seed=0)
    reference.tell(solutions, fitness)
    textbook.tell(solutions, fitness)
    np.testing.assert_allclose(textbook.cov, reference.cov * reference.parents)


def test_elitism_puts_the_previous_best_last():
    cem = SepCEM(np.zeros(N_PARAMS), pop_size=6, elitism=True, seed=0)
    population = cem.ask()
    cem.tell(population, np.array([0.0, 5.0, 1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_array_equal(cem.ask()[-1], population[1])


def test_shapes_and_dtypes():
    cem = SepCEM(np.zeros(N_PARAMS, dtype=np.float32), pop_size=7, sigma_init=1e-3, seed=0)
    population = cem.ask()
    assert population.shape == (7, N_PARAMS)
    assert population.dtype == np.float64
    assert cem.mean.dtype == np.float64 and cem.mean.shape == (N_PARAMS,)
    assert cem.cov.dtype == np.float64 and cem.cov.shape == (N_PARAMS,)
    np.testing.assert_allclose(cem.cov, 1e-3)
    np.testing.assert_allclose(cem.std, np.sqrt(1e-3))
    assert cem.parents == 3
    assert cem.weights.shape == (3,) and cem.weights.sum() == pytest.approx(1.0)
    assert np.all(np.diff(cem.weights) < 0)


def test_same_seed_same_population_and_state_dict_round_trip():
    first = SepCEM(np.zeros(N_PARAMS), pop_size=4, seed=3)
    second = SepCEM(np.zeros(N_PARAMS), pop_size=4, seed=3)
    np.testing.assert_array_equal(first.ask(), second.ask())

    first.tell(first.ask(), np.arange(4.0))
    restored = SepCEM(np.zeros(N_PARAMS), pop_size=4, seed=99)
    restored.load_state_dict(first.state_dict())
    for key in ("mean", "cov", "elite"):
        np.testing.assert_array_equal(getattr(restored, key), getattr(first, key))
    assert restored.damp == first.damp and restored.generation == first.generation == 1
    np.testing.assert_array_equal(restored.ask(), first.ask())


def test_tell_rejects_non_finite_values_naming_the_generation():
    cem = SepCEM(np.zeros(2), pop_size=2, seed=0)
    with pytest.raises(ValueError, match="generation 0"):
        cem.tell(np.array([[0.0, np.nan], [0.0, 0.0]]), np.zeros(2))
    with pytest.raises(ValueError, match="generation 0"):
        cem.tell(np.zeros((2, 2)), np.array([0.0, np.inf]))


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"pop_size": 1}, "pop_size"),
        ({"sigma_init": 0.0}, "sigma_init"),
        ({"damp": -1e-3}, "damp"),
        ({"damp_limit": -1e-5}, "damp_limit"),
        ({"parents": 11}, "parents"),
        ({"damp_decay": 1.5}, "damp_decay"),
    ],
)
def test_invalid_settings_raise_value_error_naming_them(kwargs, name):
    with pytest.raises(ValueError, match=name):
        SepCEM(np.zeros(3), **kwargs)
