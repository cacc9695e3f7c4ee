"""What is wrong: every feature's discrepancy measured − seed mean of the baseline in units of
the seed scatter (:func:`discrepancies`), the trends across tests (:func:`trend_discrepancies`)
and the vector the ranking explains (:func:`discrepancy_vector`)."""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd

from lammps_triax.discrepancy.curves import NOT_COMPARED, rank_feature_names
from lammps_triax.discrepancy.design import PlannedTest, density_groups, pressure_groups
from lammps_triax.discrepancy.features import friction_density_trend, stiffness_exponent
from lammps_triax.discrepancy.noise import seed_sigma
from lammps_triax.discrepancy.runtable import RunTable


def discrepancies(tests: Sequence[PlannedTest], runs: RunTable, lab_feat: dict, noise: pd.DataFrame,
                  seeds: Sequence[int], liquefied_fraction: float = 0.05) -> pd.DataFrame:
    """Every feature of every test: measured, simulated (seed mean of the ``base`` runs), seed
    scatter (``noise``'s σ, else that of the feature's own seeds, :func:`~.noise.seed_sigma`:
    the same floors), z = Δ/σ; plus the trends; sorted by |z|."""
    rows = []
    for t in tests:
        ok = runs.seeds("base", t.id, seeds)
        names = sorted((set(lab_feat[t.id]) & set(runs.features("base", t.id, ok[0]))) - set(NOT_COMPARED))
        for name in names:
            sim = np.array([runs.features("base", t.id, s)[name] for s in ok], float)
            meas = float(lab_feat[t.id][name])
            if not (np.isfinite(meas) and np.all(np.isfinite(sim))):
                continue
            if (t.id, name) in noise.index:
                sig = float(noise.loc[(t.id, name), "sigma"])
            else:
                sig = seed_sigma(name, sim, t.p0_kPa, liquefied_fraction)
            rows.append({"test": t.id, "kind": t.kind, "feature": name, "measured": meas,
                         "simulated": float(sim.mean()), "seed_sd": sig,
                         "z": (meas - float(sim.mean())) / sig if sig > 0 else float("nan"),
                         "ranked": name in rank_feature_names(t.kind, t.eps_end)})
    df = pd.DataFrame(rows)
    df = pd.concat([df, trend_discrepancies(tests, runs, lab_feat, noise, seeds)], ignore_index=True)
    return df.reindex(df["z"].abs().sort_values(ascending=False).index).reset_index(drop=True)


def trend_discrepancies(tests: Sequence[PlannedTest], runs: RunTable, lab_feat: dict, noise: pd.DataFrame,
                        seeds: Sequence[int]) -> pd.DataFrame:
    """Trends across tests: stiffness exponent n (E50, E01) per density group and the slope of
    φ_peak against RD per pressure; scatter from the trends of each seed's specimens or
    propagated from the features' scatter, whichever is larger (:func:`trend_row`)."""
    rows = []
    dr = [t for t in tests if t.kind == "drained"]

    def per_seed(group, fn):
        vals = []
        for s in seeds:
            if all(runs.has("base", t.id, s) for t in group):
                try:
                    vals.append(fn([runs.features("base", t.id, s) for t in group]))
                except (ValueError, ZeroDivisionError, FloatingPointError):
                    pass
        return np.array([v for v in vals if np.isfinite(v)], float)

    def propagated(group, x, name, log):
        """σ of a least-squares slope on x from the features' pooled scatter:
        σ² = Σ_i ((x_i − x̄)/Sxx)² σ_i², σ_i of ln f (relative σ) or of f."""
        x = np.asarray(x, float)
        w = (x - x.mean()) / float(((x - x.mean()) ** 2).sum())
        sig = []
        for t in group:
            if (t.id, name) not in noise.index:
                return float("nan")
            row = noise.loc[(t.id, name)]
            sig.append(row["sigma"] / abs(row["mean"]) if log else row["sigma"])
        return float(math.sqrt(np.sum(w ** 2 * np.asarray(sig) ** 2)))

    for group in density_groups(dr):
        if len({t.p0_kPa for t in group}) < 2:
            continue
        p0 = [t.p0_kPa for t in group]
        for mod in ("E50_MPa", "E01_MPa"):
            def fn(fs, mod=mod):
                return stiffness_exponent(p0, [f[mod] for f in fs]).n
            sim = per_seed(group, fn)
            try:
                meas = fn([lab_feat[t.id] for t in group])
            except (ValueError, ZeroDivisionError):
                continue
            rows.append(trend_row("+".join(t.id for t in group), f"n_{mod.split('_')[0]}", meas, sim,
                                  propagated(group, np.log(p0), mod, True)))
    for group in pressure_groups(dr):
        if len(group) < 2:
            continue
        rd = [t.rd for t in group]
        if np.ptp(rd) < 0.1:
            continue

        def fn(fs):
            return friction_density_trend(rd, [f["phi_peak_deg"] for f in fs]).slope
        sim = per_seed(group, fn)
        try:
            meas = fn([lab_feat[t.id] for t in group])
        except (ValueError, ZeroDivisionError):
            continue
        rows.append(trend_row("+".join(t.id for t in group), "dphi_peak_dRD_deg", meas, sim,
                              propagated(group, rd, "phi_peak_deg", False)))
    return pd.DataFrame(rows)


def trend_row(tests: str, name: str, meas: float, sim: np.ndarray, sigma_propagated: float = float("nan")) -> dict:
    """A trend's discrepancy; its scatter is the larger of the spread of the per-seed trends and
    the value propagated from the features' pooled scatter (few seeds give an unreliable spread)."""
    sd = float(np.std(sim, ddof=1)) if len(sim) > 1 else float("nan")
    sd = float(np.nanmax([sd, sigma_propagated])) if np.isfinite([sd, sigma_propagated]).any() else float("nan")
    mean = float(np.mean(sim)) if len(sim) else float("nan")
    return {"test": tests, "kind": "trend", "feature": name, "measured": float(meas), "simulated": mean,
            "seed_sd": sd, "z": (meas - mean) / sd if sd and np.isfinite(sd) and sd > 0 else float("nan"),
            "ranked": False}


def discrepancy_vector(tests: Sequence[PlannedTest], runs: RunTable, lab_feat: dict, seeds: Sequence[int],
                       sigma: Callable[[PlannedTest, str], float]) -> pd.Series:
    """d over (test, ranking feature), in units of ``sigma(t, feature)`` (σ_d, :func:`~.noise.sigma_d`)."""
    vals = {}
    for t in tests:
        ok = runs.seeds("base", t.id, seeds)
        for name in rank_feature_names(t.kind, t.eps_end):
            sim = [runs.features("base", t.id, s).get(name, np.nan) for s in ok]
            meas = lab_feat[t.id].get(name, np.nan)
            vals[f"{t.id}:{name}"] = (meas - float(np.mean(sim))) / sigma(t, name)
    return pd.Series(vals, dtype=float)


def drop_unsigned_features(d: pd.Series, sig: dict) -> tuple[pd.Series, dict, list[str]]:
    """(d, signatures, dropped feature names) without the features of d that some candidate's
    signature misses (NaN), so that every candidate is ranked on the same features."""
    bad = pd.Series(False, index=d.index)
    for col in sig.values():
        bad |= ~np.isfinite(col.reindex(d.index).to_numpy(float))
    lost = [n for n in d.index[bad.to_numpy()] if np.isfinite(d[n])]
    keep = d.index[~bad.to_numpy()]
    if not np.isfinite(d[keep].to_numpy(float)).any():
        return d[keep], {}, lost
    return d[keep], {k: v.reindex(keep) for k, v in sig.items()}, lost
