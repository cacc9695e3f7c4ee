"""GP-surrogate calibration (lammps_triax.discrepancy.gp_calibration) on noisy analytic objectives
whose minimum is drawn inside each test from a seeded generator."""
import numpy as np
import pytest

from lammps_triax.discrepancy.gp_calibration import calibrate
from lammps_triax.model.validation import SpecError


def bowl(x_star, noise, rng, width=0.3):
    """Batch objective: a quadratic bowl around x_star plus Gaussian noise of sd ``noise``."""
    calls = []

    def f(points):
        calls.append(len(points))
        return [float(np.sum(((p - x_star) / width) ** 2) + noise * rng.normal()) for p in points]
    f.calls = calls
    return f


@pytest.mark.parametrize("seed", range(3))
def test_finds_a_hidden_minimum_in_two_parameters_within_the_budget(seed):
    rng = np.random.default_rng(300 + seed)
    x_star = rng.uniform([0.2, -1.5], [0.8, -0.5])
    f = bowl(x_star, 0.05, rng)
    bounds = [(0.0, 1.0), (-2.0, 0.0)]
    res = calibrate(f, bounds, x0=[0.05, -1.9], budget=20, seed=seed)
    assert res.n_evaluations == 20 == sum(f.calls)
    assert f.calls[0] == 5                         # the initial design ran as one batch (2k + 1)
    span = np.array([1.0, 2.0])
    assert np.all(np.abs(res.x - x_star) < 0.1 * span), (res.x, x_star)
    assert res.objective <= res.objective_start
    for (a, b), v in zip(res.interval, x_star):   # the uncertainty interval covers the truth
        assert a - 0.05 <= v <= b + 0.05
    assert not any(res.on_bound) and res.method == "gp-ei"
    assert 0.005 < res.noise_sd < 0.5              # the noise was estimated, not assumed


def test_noise_aware_search_beats_the_bounded_scalar_search_on_a_noisy_objective():
    """Strong noise near the minimum (the specimen-chaos case): over six hidden minima, the GP's
    mean distance to the truth is smaller than the scipy search's with the same budget."""
    rng = np.random.default_rng(42)
    err = {"gp": [], "scipy": []}
    for _ in range(6):
        x_star = rng.uniform(0.3, 0.7)
        for method in err:
            f = bowl(np.array([x_star]), 0.4, np.random.default_rng(int(rng.integers(1 << 30))), width=0.25)
            res = calibrate(f, [(0.0, 1.0)], x0=[0.1], budget=10, method=method, seed=1)
            assert res.n_evaluations <= 10
            err[method].append(abs(res.x[0] - x_star))
    assert np.mean(err["gp"]) < np.mean(err["scipy"]), err


def test_never_worse_than_the_start():
    """Start at the minimum: whatever the noise makes of the others, the result is not observed
    worse than the start (it may be the start)."""
    for seed in range(3):
        rng = np.random.default_rng(900 + seed)
        f = bowl(np.array([0.5, 0.5]), 0.3, rng)
        res = calibrate(f, [(0.0, 1.0), (0.0, 1.0)], x0=[0.5, 0.5], budget=12, seed=seed)
        assert res.objective <= res.objective_start
        if res.fell_back_to_start:
            assert np.allclose(res.x, [0.5, 0.5]) and res.notes


def test_a_minimum_outside_the_bounds_is_flagged():
    rng = np.random.default_rng(5)
    res = calibrate(bowl(np.array([1.4]), 0.02, rng), [(0.0, 1.0)], x0=[0.2], budget=10)
    assert res.on_bound == [True] and res.x[0] > 0.9


def test_fallback_respects_the_budget_and_bad_input_is_one_line():
    rng = np.random.default_rng(6)
    f = bowl(np.array([0.4]), 0.0, rng)
    res = calibrate(f, [(0.0, 1.0)], x0=[0.9], budget=15, method="scipy")
    assert res.method == "scipy-powell" and res.n_evaluations <= 15 and abs(res.x[0] - 0.4) < 0.05
    with pytest.raises(SpecError, match="outside its bounds"):
        calibrate(f, [(0.0, 1.0)], x0=[1.5])
    with pytest.raises(SpecError, match="do not match"):
        calibrate(f, [(0.0, 1.0)], x0=[0.5, 0.5])
    with pytest.raises(SpecError, match="method"):
        calibrate(f, [(0.0, 1.0)], x0=[0.5], method="grid")
