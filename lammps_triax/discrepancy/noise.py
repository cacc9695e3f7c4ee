"""The noise level of a diagnosis: the seed scatter σ of every feature of every test, pooled
over tests (:func:`noise_table`), the noise of a discrepancy measured − seed mean
(:func:`sigma_d`), the covariance the density nuisance adds (:func:`noise_covariance`) and
which features carry the χ² (:func:`chi2_shares`).

Floors, so that no feature can carry the χ² on a degenerate scatter:

* the lab's resolution, σ_lab² = (r · scale)² + a²: r = ``lab_noise_rel`` (1 %) for stresses and
  moduli, a = ``lab_noise_kPa`` (1 kPa) for stresses — the order of a triaxial cell's pressure
  transducers and load cell (0.1 % of a 1 MPa range) — and a = ``lab_noise_abs`` (10⁻⁴) for strains
  (0.01 mm on a 100 mm specimen);
* a physical floor for a bounded quantity: p′ ≥ 0, and a specimen whose p′ falls below
  f · p′0 (``liquefied_fraction`` f = 5 %, r_u ≥ 0.95, the usual liquefaction criterion) is
  "liquefied, p′ ≈ 0": its p′ in that band carries no more information than a value uniform on
  [0, f p′0], σ ≥ f p′0 / √12.  Without it a sample that liquefies in every seed gives
  p′_min = 0.008 ± 0.2 kPa and one test's z of 230 (the committed medium KFS study, TMU5).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from lammps_triax.discrepancy.curves import NOT_COMPARED, feature_scale, is_relative, noise_floor, rank_feature_names, REL_FLOOR
from lammps_triax.discrepancy.design import PlannedTest, density_groups
from lammps_triax.discrepancy.runtable import RunTable


def is_effective_pressure(name: str) -> bool:
    """p′ features (bounded below by 0): p_min_kPa, p_at_…_kPa, p_at_q_peak_kPa, p_end_kPa."""
    return name.startswith("p_") and name.endswith("_kPa")


def is_liquefied(name: str, mean: float, p0_kPa: float, liquefied_fraction: float) -> bool:
    """Whether a p′ feature's seed mean lies in the liquefied band, below f p′0 (module docstring)."""
    return bool(is_effective_pressure(name) and np.isfinite(mean) and mean < liquefied_fraction * p0_kPa)


def bound_floor(name: str, mean: float, p0_kPa: float, liquefied_fraction: float) -> float:
    """The physical floor of a bounded feature (module docstring): f p′0/√12 for a p′ feature whose
    seed mean is below f p′0, else 0."""
    if is_liquefied(name, mean, p0_kPa, liquefied_fraction):
        return liquefied_fraction * p0_kPa / math.sqrt(12.0)
    return 0.0


def seed_floor(name: str, mean: float, scale: float, p0_kPa: float, liquefied_fraction: float) -> float:
    """The least seed scatter σ a feature is given: the larger of the resolution floor
    (``REL_FLOOR`` · scale for stresses and moduli, :func:`~.curves.noise_floor` for the rest)
    and :func:`bound_floor`.  The one formula for the pooled table and for a feature's own seeds."""
    floor = REL_FLOOR * scale if is_relative(name) else noise_floor(name)
    return max(floor, bound_floor(name, mean, p0_kPa, liquefied_fraction))


def seed_sigma(name: str, values, p0_kPa: float, liquefied_fraction: float = 0.05) -> float:
    """σ of a feature from its own seed values (where :func:`noise_table` has none): their standard
    deviation held to :func:`seed_floor`; NaN for fewer than two values (no scatter known)."""
    v = np.asarray(values, float)
    if len(v) < 2:
        return float("nan")
    mean = float(v.mean())
    return max(float(np.std(v, ddof=1)), seed_floor(name, mean, feature_scale(name, mean, p0_kPa), p0_kPa,
                                                   liquefied_fraction))


def noise_table(tests: Sequence[PlannedTest], runs: RunTable, seeds: Sequence[int], min_dof: int = 4,
                liquefied_fraction: float = 0.05) -> pd.DataFrame:
    """Seed scatter σ of every feature of every test (from the ``base`` runs of ``seeds``).

    The scatter of a feature is pooled over the tests of one kind and density group
    (:func:`~.design.density_groups`; groups with fewer than ``min_dof`` degrees of freedom pool
    over the whole kind): relative to :func:`~.curves.feature_scale` for moduli and stresses,
    absolute for strains and ratios, c² = ν/(ν − 2) · Σ_t (n_t − 1) var_t / scale_t² / ν with
    ν = Σ_t (n_t − 1) (the factor makes 1/c² unbiased, which the χ² of the ranking needs), then
    σ_t = max(c · scale_t, floor, bound floor)."""
    rows = []
    p0 = {t.id: t.p0_kPa for t in tests}
    for kind in ("drained", "undrained"):
        of_kind = [t for t in tests if t.kind == kind]
        if not of_kind:
            continue
        ids = {t.id for t in of_kind}
        names = sorted({n for t in of_kind for n in rank_feature_names(t.kind, t.eps_end)} |
                       {n for r in runs.rows("base") if r.test_id in ids for n in r.features if n not in NOT_COMPARED})
        for name in names:
            stats_: dict = {}
            for t in of_kind:
                v = np.array([runs.features("base", t.id, s).get(name, np.nan) for s in runs.seeds("base", t.id, seeds)],
                             float)
                v = v[np.isfinite(v)]
                if len(v) < 2:
                    continue
                scale = feature_scale(name, float(v.mean()), t.p0_kPa)
                if scale > 0:
                    stats_[t.id] = (scale, float(v.mean()), float(np.var(v, ddof=1)) / scale ** 2, len(v) - 1)

            def pooled(ids_):
                dof = sum(stats_[i][3] for i in ids_)
                if dof == 0:
                    return float("nan"), 0
                c2 = sum(stats_[i][2] * stats_[i][3] for i in ids_) / dof
                return c2 * (dof / (dof - 2) if dof > 2 else 3.0), dof

            whole = pooled(list(stats_))
            for group in density_groups(of_kind):
                gids = [t.id for t in group if t.id in stats_]
                c2, dof = pooled(gids)
                if dof < min_dof:
                    c2, dof = whole
                for i in gids:
                    scale, mean = stats_[i][0], stats_[i][1]
                    floor = seed_floor(name, mean, scale, p0[i], liquefied_fraction)
                    rows.append({"test": i, "feature": name, "mean": mean, "scale": scale,
                                 "sigma": max(math.sqrt(c2) * scale, floor), "dof": dof})
    return pd.DataFrame(rows).set_index(["test", "feature"])


def lab_sigma(name: str, scale: float, lab_noise_rel: float, lab_noise_abs: float, lab_noise_kPa: float) -> float:
    """The lab's resolution of a feature (module docstring): √((r scale)² + a²)."""
    if name.endswith("_kPa"):
        return math.hypot(lab_noise_rel * scale, lab_noise_kPa)
    return lab_noise_rel * scale if is_relative(name) else lab_noise_abs


def sigma_d(noise: pd.DataFrame, test_id: str, name: str, n_seeds: int, measured_scatter: float,
            lab_noise_rel: float, lab_noise_abs: float, lab_noise_kPa: float = 0.0) -> float:
    """Noise of measured − seed mean of n_seeds: √(σ² (s² + 1/n) + σ_lab²), s = ``measured_scatter``
    (1: the measured specimen scatters like one DEM specimen; σ_lab: :func:`lab_sigma`); NaN where
    no scatter is known (the feature is left out)."""
    if (test_id, name) not in noise.index:
        return float("nan")
    sig = noise.loc[(test_id, name), "sigma"]
    scale = noise.loc[(test_id, name), "scale"]
    lab = lab_sigma(name, scale, lab_noise_rel, lab_noise_abs, lab_noise_kPa)
    return float(math.sqrt(sig ** 2 * (measured_scatter ** 2 + 1 / n_seeds) + lab ** 2))


def chi2_shares(d: pd.Series, top: int = 10) -> pd.DataFrame:
    """The features that carry most of χ² = Σ d_i² (d in noise units): d, d², share, cumulative."""
    d = d[np.isfinite(d)]
    total = float((d ** 2).sum())
    out = pd.DataFrame({"d": d, "chi2": d ** 2})
    out["share"] = out["chi2"] / total if total > 0 else 0.0
    out = out.sort_values("chi2", ascending=False)
    out["cumulative"] = out["share"].cumsum()
    return out.head(top)


def noise_covariance(names: Sequence[str], tests: Sequence[PlannedTest], sig_density: pd.Series,
                     density_nuisance: dict) -> np.ndarray:
    """Covariance of the discrepancy vector in σ_d units: I + Σ_t σ_μ,t² s_t s_tᵀ (density nuisance,
    s_t the density signature of test t, σ_μ,t the uncertainty of its matched μ_prep)."""
    c = np.eye(len(names))
    if sig_density is None or not len(sig_density):
        return c
    for t in tests:
        sig_mu = density_nuisance.get(t.id, {}).get("sigma_mu", float("nan"))
        if not np.isfinite(sig_mu):
            continue
        v = np.array([sig_density.get(n, 0.0) if n.startswith(f"{t.id}:") else 0.0 for n in names], float)
        v = np.nan_to_num(v)
        c += sig_mu ** 2 * np.outer(v, v)
    return c


def e0_scatter(tests: Sequence[PlannedTest], runs: RunTable, seeds: Sequence[int]) -> float:
    """Seed scatter of e0 at fixed μ_prep (the ``base`` runs), pooled over the tests."""
    v, dof = 0.0, 0
    for t in tests:
        e = [runs.e_prep("base", t.id, s) for s in runs.seeds("base", t.id, seeds)]
        if len(e) > 1:
            v += float(np.var(e, ddof=1)) * (len(e) - 1)
            dof += len(e) - 1
    return math.sqrt(v / dof) if dof else 0.0
