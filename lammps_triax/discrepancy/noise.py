"""The noise level of a diagnosis: the seed scatter σ of every feature of every test, pooled
over tests (:func:`noise_table`), the noise of a discrepancy measured − seed mean
(:func:`sigma_d`) and the covariance the density nuisance adds (:func:`noise_covariance`)."""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from lammps_triax.discrepancy.curves import NOT_COMPARED, feature_scale, is_relative, noise_floor, rank_feature_names, REL_FLOOR
from lammps_triax.discrepancy.design import PlannedTest, density_groups
from lammps_triax.discrepancy.runtable import RunTable


def noise_table(tests: Sequence[PlannedTest], runs: RunTable, seeds: Sequence[int], min_dof: int = 4) -> pd.DataFrame:
    """Seed scatter σ of every feature of every test (from the ``base`` runs of ``seeds``).

    The scatter of a feature is pooled over the tests of one kind and density group
    (:func:`~.design.density_groups`; groups with fewer than ``min_dof`` degrees of freedom pool
    over the whole kind): relative to :func:`~.curves.feature_scale` for moduli and stresses,
    absolute for strains and ratios, c² = ν/(ν − 2) · Σ_t (n_t − 1) var_t / scale_t² / ν with
    ν = Σ_t (n_t − 1) (the factor makes 1/c² unbiased, which the χ² of the ranking needs), then
    σ_t = max(c · scale_t, floor)."""
    rows = []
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
                    floor = REL_FLOOR * scale if is_relative(name) else noise_floor(name)
                    rows.append({"test": i, "feature": name, "mean": mean, "scale": scale,
                                 "sigma": max(math.sqrt(c2) * scale, floor), "dof": dof})
    return pd.DataFrame(rows).set_index(["test", "feature"])


def sigma_d(noise: pd.DataFrame, test_id: str, name: str, n_seeds: int, measured_scatter: float,
            lab_noise_rel: float, lab_noise_abs: float) -> float:
    """Noise of measured − seed mean of n_seeds: √(σ² (s² + 1/n) + σ_lab²), s = ``measured_scatter``
    (1: the measured specimen scatters like one DEM specimen); NaN where no scatter is known
    (the feature is left out)."""
    if (test_id, name) not in noise.index:
        return float("nan")
    sig = noise.loc[(test_id, name), "sigma"]
    scale = noise.loc[(test_id, name), "scale"]
    lab = lab_noise_rel * scale if is_relative(name) else lab_noise_abs
    return float(math.sqrt(sig ** 2 * (measured_scatter ** 2 + 1 / n_seeds) + lab ** 2))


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
