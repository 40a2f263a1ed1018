"""PSO optimiser: convergence on known minima, box constraints, seeding, reproducibility."""

from __future__ import annotations

import numpy as np
import pytest

from tracking.pso import PSOConfig, pso_minimise


def _sphere(centre: np.ndarray):
    return lambda X: np.sum((X - centre) ** 2, axis=1)


def test_converges_to_known_minimum() -> None:
    rng = np.random.default_rng(0)
    c = np.array([0.3, -0.2, 0.5, 0.1, -0.4])
    res = pso_minimise(_sphere(c), np.zeros(5), 0.3, PSOConfig(32, 60), rng)
    np.testing.assert_allclose(res.x, c, atol=1e-3)
    assert res.n_evaluations == 32 * 61
    assert np.all(np.diff(res.history) <= 0), "best-so-far must never get worse"


def test_box_constraints_hold_and_clip_optimum_to_bound() -> None:
    rng = np.random.default_rng(1)
    c = np.array([2.0, 0.0, -3.0])
    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    seen: list[np.ndarray] = []

    def f(X: np.ndarray) -> np.ndarray:
        seen.append(X.copy())
        return _sphere(c)(X)

    res = pso_minimise(f, np.zeros(3), 0.5, PSOConfig(16, 30), rng, lower=lo, upper=hi)
    allX = np.concatenate(seen)
    assert np.all(allX >= lo - 1e-12) and np.all(allX <= hi + 1e-12)
    np.testing.assert_allclose(res.x, [1.0, 0.0, -1.0], atol=1e-3)


def test_seed_particle_and_velocity_prediction_are_evaluated() -> None:
    rng = np.random.default_rng(2)
    x0 = np.array([1.0, 1.0])
    v = np.array([0.5, -0.25])
    first: list[np.ndarray] = []

    def f(X: np.ndarray) -> np.ndarray:
        if not first:
            first.append(X.copy())
        return np.sum(X**2, axis=1)

    pso_minimise(f, x0, 0.1, PSOConfig(8, 0), rng, velocity=v)
    np.testing.assert_allclose(first[0][0], x0, atol=0)
    np.testing.assert_allclose(first[0][1], x0 + v, atol=0)


def test_zero_generations_returns_best_seed() -> None:
    rng = np.random.default_rng(3)
    res = pso_minimise(_sphere(np.zeros(2)), np.zeros(2), 1.0, PSOConfig(4, 0), rng)
    np.testing.assert_allclose(res.x, 0.0, atol=0)
    assert res.f == 0.0


def test_same_seed_same_result_different_seed_differs() -> None:
    f = _sphere(np.array([0.2, 0.1, -0.3]))
    a = pso_minimise(f, np.zeros(3), 0.3, PSOConfig(8, 5), np.random.default_rng(7))
    b = pso_minimise(f, np.zeros(3), 0.3, PSOConfig(8, 5), np.random.default_rng(7))
    c = pso_minimise(f, np.zeros(3), 0.3, PSOConfig(8, 5), np.random.default_rng(8))
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)


def test_project_keeps_unit_norm() -> None:
    rng = np.random.default_rng(4)

    def proj(X: np.ndarray) -> np.ndarray:
        return X / np.linalg.norm(X, axis=1, keepdims=True)

    target = np.array([0.0, 0.0, 1.0])
    res = pso_minimise(lambda X: -X @ target, np.array([1.0, 0.0, 0.0]), 0.5, PSOConfig(16, 30), rng,
                       project=proj)
    assert abs(np.linalg.norm(res.x) - 1.0) < 1e-9
    np.testing.assert_allclose(res.x, target, atol=2e-2)


def test_non_finite_objective_values_are_worst() -> None:
    rng = np.random.default_rng(5)
    f = lambda X: np.where(X[:, 0] > 0.5, np.nan, (X[:, 0] - 1.0) ** 2)  # noqa: E731
    res = pso_minimise(f, np.zeros(1), 0.3, PSOConfig(8, 20), rng)
    assert res.x[0] <= 0.5 and np.isfinite(res.f)


@pytest.mark.parametrize("kwargs", [dict(n_particles=1), dict(n_generations=-1),
                                    dict(cognitive=1.0, social=1.0), dict(randomise_fraction=1.0)])
def test_bad_config_raises(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        PSOConfig(**kwargs)


def test_budget_parsing() -> None:
    c = PSOConfig.from_budget("64x25")
    assert (c.n_particles, c.n_generations, c.n_evaluations) == (64, 25, 64 * 26)
    with pytest.raises(ValueError, match="64x25"):
        PSOConfig.from_budget("64-25")


def test_bad_inputs_raise() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError):
        pso_minimise(_sphere(np.zeros(2)), np.array([np.nan, 0.0]), 0.1, PSOConfig(4, 1), rng)
    with pytest.raises(ValueError):
        pso_minimise(_sphere(np.zeros(2)), np.zeros(2), 0.1, PSOConfig(4, 1), rng, lower=1.0, upper=0.0)
    with pytest.raises(ValueError, match="expected 4 values"):
        pso_minimise(lambda X: np.zeros(3), np.zeros(2), 0.1, PSOConfig(4, 1), rng)
