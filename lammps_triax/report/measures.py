"""Numbers that test the study's statements, from a shear curve (DEM run or lab test, same columns).

Curves: ``eps_a``, ``eps_v`` as fractions, ``q_kPa``, ``p_kPa`` (and ``Z`` for DEM), strains from
the stage start.  Results: strains in %, stresses in kPa.

    at(c, col, ε)          linear interpolation at ε_a = ε (NaN beyond the curve's end)
    dilatancy(c, a, b)     d ε_v / d ε_a, least-squares slope over a ≤ ε_a ≤ b (drained)
    cs_strain(c)           ε_a from which |d ε_v/d ε_a| over a 2 % window stays below CS_RATE
                           (the start of the critical state; NaN if never)
    qss(c)                 the quasi-steady state of an undrained path: the minimum of p′ after the
                           first q peak, if p′ falls below (1 − QSS_DROP) p′0 there and rises again
                           by QSS_DROP p′0 afterwards; with the instability state (IS) at the q peak
    eta_end(c)             stress ratio q/p′ averaged over the last END_WINDOW of ε_a (the SSL slope M)
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np
import pandas as pd

from lammps_triax.yade.compare import _at

#: |d ε_v/d ε_a| below which a drained sample is at critical state (volume no longer changing)
CS_RATE = 0.05
#: fraction of p′0 by which p′ must fall (and then rise again) for a quasi-steady state
QSS_DROP = 0.05
#: axial-strain window (fraction) at the end of a curve over which the SSL slope is averaged
END_WINDOW = 0.01


def at(c: pd.DataFrame, col: str, eps: float) -> float:
    """Value of ``col`` at ε_a = eps (fraction), % for strains; NaN beyond the curve."""
    if len(c) == 0:
        return math.nan
    v = _at(c.reset_index(drop=True), col, eps)
    return 100 * v if col.startswith("eps") else v


def end_strain(c: pd.DataFrame) -> float:
    """Largest ε_a of the curve (fraction)."""
    return float(c.eps_a.max()) if len(c) else math.nan


def dilatancy(c: pd.DataFrame, a: float, b: float) -> float:
    """Least-squares slope d ε_v / d ε_a over a ≤ ε_a ≤ b (contraction positive: < 0 dilates)."""
    w = c[(c.eps_a >= a) & (c.eps_a <= b)][["eps_a", "eps_v"]].dropna()
    if len(w) < 3 or w.eps_a.max() - w.eps_a.min() < 0.5 * (b - a):
        return math.nan
    return float(np.polyfit(w.eps_a, w.eps_v, 1)[0])


def cs_strain(c: pd.DataFrame, window: float = 0.02, step: float = 0.005) -> float:
    """ε_a (%) from which the dilatancy rate over every later ``window`` stays below CS_RATE; NaN if never."""
    end = end_strain(c)
    starts = np.arange(0.02, end - window + 1e-12, step)
    rates = np.array([dilatancy(c, s, s + window) for s in starts])
    ok = np.abs(rates) < CS_RATE
    for k in range(len(starts)):
        if ok[k:].all() and len(ok[k:]):
            return 100 * float(starts[k])
    return math.nan


def qss(c: pd.DataFrame) -> dict:
    """Quasi-steady state and instability state of an undrained stress path (see the module docstring)."""
    c = c.dropna(subset=["p_kPa", "q_kPa"]).reset_index(drop=True)
    p0 = float(c.p_kPa.iloc[0])
    out = {"p0": p0, "p_min": float(c.p_kPa.min()), "reached": False, "p_qss": math.nan, "q_qss": math.nan,
           "eps_qss": math.nan, "q_is": math.nan, "p_is": math.nan, "eps_is": math.nan}
    k = int(c.p_kPa.idxmin())
    after = c.p_kPa.iloc[k:]
    if c.p_kPa.iloc[k] <= (1 - QSS_DROP) * p0 and after.max() - c.p_kPa.iloc[k] >= QSS_DROP * p0:
        out.update(reached=True, p_qss=float(c.p_kPa.iloc[k]), q_qss=float(c.q_kPa.iloc[k]),
                   eps_qss=100 * float(c.eps_a.iloc[k]))
        before = c.iloc[:k + 1]
        j = int(before.q_kPa.idxmax())
        if before.q_kPa.iloc[j] > c.q_kPa.iloc[k] * (1 + QSS_DROP):   # q falls from the IS to the QSS
            out.update(q_is=float(before.q_kPa.iloc[j]), p_is=float(before.p_kPa.iloc[j]),
                       eps_is=100 * float(before.eps_a.iloc[j]))
    return out


def eta_end(c: pd.DataFrame, window: float = END_WINDOW) -> float:
    """Mean q/p′ over the last ``window`` of axial strain (the slope of the steady-state line)."""
    c = c.dropna(subset=["p_kPa", "q_kPa"])
    w = c[c.eps_a >= end_strain(c) - window]
    w = w[w.p_kPa > 1.0]
    return float((w.q_kPa / w.p_kPa).mean()) if len(w) else math.nan


def z_stats(c: pd.DataFrame) -> dict:
    """Z at the start, its minimum (with ε_a and p′ there) and at the end."""
    k = int(c.Z.idxmin())
    return {"Z0": float(c.Z.iloc[0]), "Z_min": float(c.Z.iloc[k]), "eps_Zmin": 100 * float(c.eps_a.iloc[k]),
            "p_Zmin": float(c.p_kPa.iloc[k]), "Z_end": float(c.Z.iloc[-1])}


def rel(a: float, b: float) -> float:
    """(a − b)/|b|."""
    return (a - b) / abs(b) if b and math.isfinite(b) and math.isfinite(a) else math.nan


def fmt(v: Optional[float], nd: int = 3) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v:.{nd}g}"
