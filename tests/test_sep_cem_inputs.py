"""
SepCEM's contract at its edges: the reference code's defaults, what it accepts (any array shape for the mean, a
column of fitness values), what it refuses and what the refusal says, and that a refused ``tell()`` changes nothing.
Written to kill the mutants that benchmarks/mutation.py found alive (benchmarks/results/mutation/summary.md).
"""

import numpy as np
import pytest

from sb3_cem.sep_cem import SepCEM, check_integer


def test_defaults_are_the_cem_rl_reference_settings():
    # ES.py of the CEM-RL code: sigma_init 1e-3 (a variance: std ~0.032), damp 1e-3 decaying by 0.95 towards 1e-5.
    cem = SepCEM(np.zeros(4), seed=0)
    np.testing.assert_allclose(cem.std, np.sqrt(1e-3))
    assert cem.pop_size == 10 and cem.parents == 5
    for _ in range(400):
        cem.tell(cem.ask(), np.arange(10.0))
    assert cem.damp == pytest.approx(1e-5, rel=1e-6)
    first = SepCEM(np.zeros(4), seed=0)
    first.tell(first.ask(), np.arange(10.0))
    assert first.damp == pytest.approx(0.95 * 1e-3 + 0.05 * 1e-5)


def test_a_mean_of_any_shape_is_searched_as_one_flat_vector():
    cem = SepCEM(np.arange(6.0).reshape(2, 3), pop_size=4, seed=0)
    assert cem.n_params == 6
    assert cem.ask().shape == (4, 6)


def test_a_column_of_fitness_values_ranks_like_the_flat_one():
    solutions = np.array([[1.0, 0.0], [2.0, 2.0], [3.0, -1.0], [4.0, 4.0]])
    fitness = np.array([0.0, 3.0, 1.0, 2.0])
    flat, column = (SepCEM(np.zeros(2), pop_size=4, seed=0) for _ in range(2))
    flat.tell(solutions, fitness)
    column.tell(solutions, fitness.reshape(-1, 1))
    np.testing.assert_array_equal(column.mean, flat.mean)
    np.testing.assert_array_equal(column.elite, solutions[1])


def test_a_fresh_distribution_has_no_elite_yet_and_its_state_restores():
    fresh = SepCEM(np.ones(3), pop_size=4, seed=0)
    assert fresh.elite_fitness == -np.inf  # worse than any real score
    restored = SepCEM(np.zeros(3), pop_size=4, seed=1)
    restored.load_state_dict(fresh.state_dict())
    assert restored.elite_fitness == -np.inf
    np.testing.assert_array_equal(restored.mean, fresh.mean)


def test_a_restored_distribution_keeps_the_best_score_seen():
    cem = SepCEM(np.zeros(3), pop_size=4, seed=0)
    cem.tell(cem.ask(), np.array([1.0, 7.5, 2.0, 3.0]))
    restored = SepCEM(np.zeros(3), pop_size=4, seed=1)
    restored.load_state_dict(cem.state_dict())
    assert restored.elite_fitness == 7.5
    with pytest.raises(ValueError, match=r"State has \(3,\) parameters, this SepCEM has \(2,\)"):
        SepCEM(np.zeros(2), pop_size=4).load_state_dict(cem.state_dict())


@pytest.mark.parametrize(
    "solutions, fitness, message",
    [
        (np.zeros((4, 3)), np.zeros(4), r"solutions must have shape \(n, 2\), got \(4, 3\)"),
        (np.zeros(2), np.zeros(1), r"solutions must have shape \(n, 2\), got \(2,\)"),
        (np.zeros((3, 2)), np.zeros(2), "Got 3 solutions but 2 fitness values"),
        (np.zeros((1, 2)), np.zeros(1), "tell\\(\\) needs at least parents=2 solutions, got 1"),
    ],
)
def test_a_refused_tell_says_why_and_leaves_the_distribution_as_it_was(solutions, fitness, message):
    cem = SepCEM(np.zeros(2), pop_size=4, seed=0)
    before = cem.state_dict()
    with pytest.raises(ValueError, match=message):
        cem.tell(solutions, fitness)
    after = cem.state_dict()
    for key in ("mean", "cov", "elite"):
        np.testing.assert_array_equal(after[key], before[key])
    assert (after["damp"], after["generation"]) == (before["damp"], before["generation"])


def test_a_non_finite_initial_mean_is_refused():
    with pytest.raises(ValueError, match="initial mean of SepCEM must be finite"):
        SepCEM(np.array([0.0, np.nan]))


@pytest.mark.parametrize(
    "value, maximum, message",
    [
        (1, None, "pop_size must be an integer >= 2, got 1"),
        (3.0, None, r"pop_size must be an integer >= 2, got 3\.0"),
        (2.5, None, r"pop_size must be an integer >= 2, got 2\.5"),
        (True, None, "pop_size must be an integer >= 2, got True"),
        (6, 5, r"pop_size must be an integer in \[2, 5\], got 6"),
        (1, 5, r"pop_size must be an integer in \[2, 5\], got 1"),
    ],
)
def test_counts_must_be_integers_in_range_and_the_error_gives_the_range(value, maximum, message):
    with pytest.raises(ValueError, match=message):
        check_integer("pop_size", value, minimum=2, maximum=maximum)
    if maximum is None:
        with pytest.raises(ValueError, match=message):
            SepCEM(np.zeros(3), pop_size=value)


@pytest.mark.parametrize("value", [2, np.int64(5), 5])
def test_integers_in_range_are_accepted(value):
    check_integer("pop_size", value, minimum=2, maximum=5)


def test_unsigned_integer_scores_rank_the_highest_first():
    # e.g. the number of steps each candidate stayed up, counted as np.uint32: negating them must not wrap
    # (wrapped, a score of 0 would rank first).
    solutions = np.array([[1.0], [2.0], [3.0], [4.0]])
    by_count = SepCEM(np.zeros(1), pop_size=4, seed=0)
    by_count.tell(solutions, np.array([0, 400, 20, 30], dtype=np.uint32))
    by_float = SepCEM(np.zeros(1), pop_size=4, seed=0)
    by_float.tell(solutions, np.array([0.0, 400.0, 20.0, 30.0]))
    np.testing.assert_array_equal(by_count.mean, by_float.mean)
    assert by_count.elite_fitness == 400.0
