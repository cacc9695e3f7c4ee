"""The curves and features a diagnosis compares: features of one curve cut at the test's strain
(those of :mod:`.features` plus q, eps_v or p′ at fixed strains), the features that enter the
ranking, what their scatter is relative to, and the curve error of a model on a test (the
seed-mean curve and its jackknife standard error)."""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from lammps_triax.discrepancy.features import (curve_errors, drained_features, first_crossing, secant_modulus_MPa,
                                             undrained_features)

#: axial strains at which q (and eps_v or p′) become features, where the curves reach them
STRAIN_POINTS = (0.005, 0.01, 0.02, 0.05, 0.10, 0.20)
#: features that enter the discrepancy vector of the ranking (besides the strain points)
RANK_FEATURES = {"drained": ("E01_MPa", "E50_MPa", "eta_peak", "dil_min", "eps_v_max"),
                 "undrained": ("E01_MPa", "p_min_kPa")}
#: features that say nothing about the model (reference state, void ratio: matched by RD, not e)
NOT_COMPARED = ("q0_kPa", "p0_kPa", "eps_a_end", "e_end")
#: noise floor of a feature: relative for stresses and moduli, absolute for the rest
REL_FLOOR = 0.01
ABS_FLOOR = {"eps_v": 1e-4, "eta": 0.005, "dil": 0.01, "phi": 0.2}


def _label(eps: float) -> str:
    return f"{100 * eps:g}pct".replace(".", "p")


def strain_points(eps_end: float) -> tuple[float, ...]:
    return tuple(s for s in STRAIN_POINTS if s <= 0.98 * eps_end)


def _at(curve: pd.DataFrame, col: str, eps: float) -> float:
    return first_crossing(curve["eps_a"].to_numpy(float), curve[col].to_numpy(float), eps)


def curve_features(curve: pd.DataFrame, kind: str, eps_end: float) -> dict[str, float]:
    """Features of one curve cut at ``eps_end``: those of :func:`~.features.drained_features` /
    :func:`~.features.undrained_features` plus q (and eps_v, or p′) at :data:`STRAIN_POINTS`
    below eps_end, and for undrained curves the secant modulus E01 at 0.1 %."""
    c = curve[curve["eps_a"] <= eps_end * (1 + 1e-9)].reset_index(drop=True)
    pts = strain_points(eps_end)
    if kind == "drained":
        f = drained_features(c).as_dict()
        for s in pts:
            f[f"q_at_{_label(s)}_kPa"] = _at(c, "q_kPa", s)
            f[f"eps_v_at_{_label(s)}"] = _at(c, "eps_v", s)
        return f
    f = undrained_features(c, strains=pts).as_dict()
    f["E01_MPa"] = secant_modulus_MPa(c, 0.001)
    return f


def rank_feature_names(kind: str, eps_end: float) -> list[str]:
    pts = strain_points(eps_end)
    names = list(RANK_FEATURES[kind])
    for s in pts:
        names.append(f"q_at_{_label(s)}_kPa")
        names.append(f"eps_v_at_{_label(s)}" if kind == "drained" else f"p_at_{_label(s)}_kPa")
    if kind == "drained" and eps_end >= 0.15:
        names.append("eta_cs")
    return names


def is_relative(name: str) -> bool:
    return name.endswith("_kPa") or name.endswith("_MPa")


def feature_scale(name: str, mean: float, p0_kPa: float) -> float:
    """What a feature's scatter is relative to: |mean| for moduli, max(|mean|, p′0/10) for stresses
    (a stress near zero, e.g. the q of an instability that does not occur, has no relative
    scatter), 1 for strains and ratios (absolute scatter)."""
    if name.endswith("_MPa"):
        return abs(mean)
    if name.endswith("_kPa"):
        return max(abs(mean), 0.1 * p0_kPa)
    return 1.0


def noise_floor(name: str) -> float:
    for k, v in ABS_FLOOR.items():
        if name.startswith(k):
            return v
    return ABS_FLOOR["eta"]


def curve_error(sim: pd.DataFrame, lab: pd.DataFrame, kind: str) -> tuple[float, dict[str, float]]:
    """Mean of the normalised RMSEs of :func:`~.features.curve_errors` (drained: q, eps_v;
    undrained: p′, q, q–p′ path) and the components."""
    ce = curve_errors(sim, lab, kind).as_dict()
    return float(np.nanmean(list(ce.values()))), ce


def mean_curve(curves: Sequence[pd.DataFrame], n: int = 201) -> pd.DataFrame:
    """The seed-mean response: every curve resampled at n axial strains over their common range
    (linear interpolation) and averaged column by column."""
    lo = max(float(c["eps_a"].min()) for c in curves)
    hi = min(float(c["eps_a"].max()) for c in curves)
    grid = np.linspace(lo, hi, n)
    out = {"eps_a": grid}
    for col in ("eps_v", "q_kPa", "p_kPa", "e"):
        ys = []
        for c in curves:
            x, y = c["eps_a"].to_numpy(float), c[col].to_numpy(float)
            order = np.argsort(x, kind="stable")
            ys.append(np.interp(grid, x[order], y[order]))
        out[col] = np.mean(ys, axis=0)
    out["u_kPa"] = np.full(n, np.nan)
    return pd.DataFrame(out)


def model_error(curves: Sequence[pd.DataFrame], lab: pd.DataFrame, kind: str) -> tuple[float, float]:
    """Curve error of a model on one test: :func:`curve_error` of the seed-mean curve
    (:func:`mean_curve`), and its jackknife standard error over the seeds,
    se = √((n − 1)/n Σ_i (E_(i) − Ē)²), E_(i) the error of the mean without seed i."""
    e = curve_error(mean_curve(curves), lab, kind)[0]
    n = len(curves)
    if n < 2:
        return e, float("nan")
    jk = np.array([curve_error(mean_curve([c for j, c in enumerate(curves) if j != i]), lab, kind)[0]
                   for i in range(n)])
    return e, float(math.sqrt((n - 1) / n * np.sum((jk - jk.mean()) ** 2)))
