"""Sample-efficient calibration of a few parameters on a noisy objective: a Gaussian-process
surrogate with expected improvement (scikit-learn), scipy's bounded search as the fallback.

The objective (a curve error over several tests and seeds) is expensive — each evaluation is a
batch of DEM runs — and noisy: DEM specimens are chaotic, so two parameter values 10 % apart can
swap order from seed to seed.  A bounded scalar search on it picks noise.  Here the objective is
modelled as

    f(x) = g(x) + ε,   g ~ GP(0, σ_f² Matérn₅/₂(ℓ)),   ε ~ N(0, σ_n²),

on the unit cube of the fit coordinates (:class:`~.mechanisms.Parameter`: value or its log).
The hyper-parameters σ_f, ℓ (one per axis) and σ_n are fitted by maximum marginal likelihood
(sklearn's ``GaussianProcessRegressor`` with a ``WhiteKernel``), so the noise is estimated from
the evaluations, not assumed.  The design:

1. an initial space-filling set: the start x₀ plus a scrambled Sobol sample, ``n_init`` points
   in all (default 2k + 1 for k parameters);
2. then one point at a time, the maximiser of the expected improvement over the best posterior
   mean among the points evaluated (noisy EI), until the budget (default 10 per parameter: the
   usual size of a GP emulator design) is spent.

The result is the evaluated point with the lowest posterior mean — the noise-aware best — and
never one whose observed objective is worse than the start's: then the start is returned.  Its
uncertainty: the set of parameters whose posterior mean lies within one noise σ_n of the best
(they cannot be told from it by one evaluation), projected on each axis; a result within 2 % of
the width of a bound is flagged ``on_bound``.
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from lammps_triax.model.validation import SpecError

#: objective of a batch of points (fit coordinates) -> their values (NaN for a failed evaluation)
BatchObjective = Callable[[list[np.ndarray]], list[float]]
ON_BOUND = 0.02


@dataclass(frozen=True)
class Calibrated:
    """Outcome of :func:`calibrate`; coordinates are fit coordinates (value or log value)."""

    x: np.ndarray                    # the result
    objective: float                 # its observed objective
    objective_start: float           # the start's observed objective
    predicted: float                 # posterior mean at x (NaN for the scipy fallback)
    noise_sd: float                  # fitted σ_n (NaN for the fallback)
    interval: list[tuple[float, float]]   # per axis: where the posterior mean is within σ_n of the best
    on_bound: list[bool]
    evaluations: list[tuple[np.ndarray, float]]
    method: str                      # "gp-ei" or "scipy-<name>"
    fell_back_to_start: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def n_evaluations(self) -> int:
        return len(self.evaluations)

    def as_dict(self) -> dict:
        return {"x": [float(v) for v in self.x], "objective": self.objective,
                "objective_start": self.objective_start, "predicted": self.predicted,
                "noise_sd": self.noise_sd, "interval": [list(map(float, iv)) for iv in self.interval],
                "on_bound": list(self.on_bound), "method": self.method,
                "fell_back_to_start": self.fell_back_to_start, "n_evaluations": self.n_evaluations,
                "evaluations": [{"x": [float(v) for v in e[0]], "objective": float(e[1])} for e in self.evaluations],
                "notes": list(self.notes)}


def _check(bounds, x0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    b = np.asarray(bounds, dtype=float)
    x = np.asarray(x0, dtype=float).ravel()
    if b.ndim != 2 or b.shape[1] != 2 or b.shape[0] != x.size or x.size == 0:
        raise SpecError(f"calibration: bounds {b.shape} do not match the start point of {x.size} parameters")
    if np.any(b[:, 1] <= b[:, 0]) or np.any(x < b[:, 0]) or np.any(x > b[:, 1]):
        raise SpecError(f"calibration: start {x.tolist()} outside its bounds {b.tolist()} (or empty bounds)")
    return b[:, 0], b[:, 1], x


def _on_bound(x, lo, hi) -> list[bool]:
    w = hi - lo
    return [bool(v - a < ON_BOUND * s or b - v < ON_BOUND * s) for v, a, b, s in zip(x, lo, hi, w)]


def _gp(k: int, seed: int):
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel
    kernel = (ConstantKernel(1.0, (1e-3, 1e3)) * Matern(length_scale=np.full(k, 0.3), length_scale_bounds=(0.03, 10.0), nu=2.5)
              + WhiteKernel(0.05, (1e-6, 1e1)))
    return GaussianProcessRegressor(kernel=kernel, normalize_y=True, n_restarts_optimizer=1, random_state=seed)


def calibrate(objective: BatchObjective, bounds: Sequence[tuple[float, float]], x0: Sequence[float],
              budget: int | None = None, n_init: int | None = None, seed: int = 0,
              method: str = "gp") -> Calibrated:
    """Minimise a noisy, expensive ``objective`` within ``bounds`` from ``x0`` (module docstring).

    ``objective`` takes a list of points and returns their values, so that a batch (the initial
    design) can run in parallel.  ``budget``: evaluations in all, the start included (default 10
    per parameter); ``method``: "gp", or "scipy" for the fallback (also used when scikit-learn is
    missing)."""
    lo, hi, x0 = _check(bounds, x0)
    k = x0.size
    budget = int(budget or 10 * k)
    n_init = int(n_init or min(2 * k + 1, budget))
    if budget < 2 or not 1 <= n_init <= budget:
        raise SpecError(f"calibration: budget {budget} and initial design {n_init} must satisfy 1 <= n_init <= budget, budget >= 2")
    if method == "gp":
        try:
            import sklearn  # noqa: F401
        except ImportError:
            method = "scipy"
    if method == "scipy":
        return _scipy(objective, lo, hi, x0, budget)
    if method != "gp":
        raise SpecError(f"calibration method {method!r}: use 'gp' or 'scipy'")
    rng = np.random.default_rng(seed)
    span = hi - lo
    to_unit = lambda x: (np.asarray(x) - lo) / span       # noqa: E731
    from_unit = lambda u: lo + np.asarray(u) * span       # noqa: E731
    design = [x0]
    if n_init > 1:
        sob = stats.qmc.Sobol(k, scramble=True, seed=rng).random(1 << max(1, math.ceil(math.log2(n_init - 1))))
        design += [from_unit(u) for u in sob[: n_init - 1]]
    xs, ys = [], []

    def evaluate(points):
        vals = objective([np.array(p, dtype=float) for p in points])
        if len(vals) != len(points):
            raise SpecError(f"calibration: the objective returned {len(vals)} values for {len(points)} points")
        for p, v in zip(points, vals):
            xs.append(np.array(p, dtype=float))
            ys.append(float(v))

    evaluate(design)
    if not np.isfinite(ys[0]):
        raise SpecError("calibration: the objective failed at the start point")
    gp = _gp(k, seed)
    notes = []
    while True:
        ok = np.isfinite(ys)
        U, Y = to_unit(np.array(xs)[ok]), np.array(ys)[ok]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")      # hyper-parameters at their bounds: harmless here
            gp.fit(U, Y)
        if len(xs) >= budget:
            break
        mu_seen = gp.predict(U)
        best = float(np.min(mu_seen))
        cand = rng.random((1024, k))
        m, s = gp.predict(cand, return_std=True)
        s = np.maximum(s, 1e-12)
        z = (best - m) / s
        ei = (best - m) * stats.norm.cdf(z) + s * stats.norm.pdf(z)
        evaluate([from_unit(cand[int(np.argmax(ei))])])
    ok = np.isfinite(ys)
    X, Y = np.array(xs)[ok], np.array(ys)[ok]
    mu = gp.predict(to_unit(X))
    i = int(np.argmin(mu))
    noise_sd = float(math.sqrt(gp.kernel_.k2.noise_level) * gp._y_train_std)
    x_best, y_best, fell_back = X[i], float(Y[i]), False
    if y_best > ys[0]:      # never worse than the start on the objective as evaluated
        x_best, y_best, fell_back = xs[0], ys[0], True
        notes.append("the noise-aware best evaluated point was observed worse than the start: start kept")
    cloud = rng.random((4000, k))
    mc = gp.predict(cloud)
    near = cloud[mc <= float(gp.predict(to_unit(x_best)[None])[0]) + noise_sd]
    near = np.vstack([near, to_unit(x_best)[None]])
    interval = [(float(from_unit_j), float(to_j)) for from_unit_j, to_j in
                zip(lo + near.min(axis=0) * span, lo + near.max(axis=0) * span)]
    return Calibrated(x=np.array(x_best), objective=y_best, objective_start=float(ys[0]),
                      predicted=float(gp.predict(to_unit(x_best)[None])[0]), noise_sd=noise_sd,
                      interval=interval, on_bound=_on_bound(x_best, lo, hi),
                      evaluations=list(zip(xs, ys)), method="gp-ei", fell_back_to_start=fell_back, notes=notes)


def _scipy(objective: BatchObjective, lo, hi, x0, budget: int) -> Calibrated:
    """Fallback: scipy's bounded Powell search, one point at a time, within the budget."""
    from scipy.optimize import minimize
    xs, ys = [], []

    def f(x):
        if len(xs) >= budget:
            return float(np.min(ys))          # budget spent: a flat objective ends the search
        v = float(objective([np.array(x, dtype=float)])[0])
        xs.append(np.array(x, dtype=float))
        ys.append(v)
        return v if np.isfinite(v) else float("inf")

    f(x0)
    if not np.isfinite(ys[0]):
        raise SpecError("calibration: the objective failed at the start point")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minimize(f, x0, method="Powell", bounds=list(zip(lo, hi)), options={"maxfev": budget, "xtol": 1e-3})
    i = int(np.nanargmin(ys))
    return Calibrated(x=xs[i], objective=float(ys[i]), objective_start=float(ys[0]), predicted=float("nan"),
                      noise_sd=float("nan"), interval=[(float("nan"), float("nan"))] * len(x0),
                      on_bound=_on_bound(xs[i], lo, hi), evaluations=list(zip(xs, ys)), method="scipy-powell")
