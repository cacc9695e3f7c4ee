"""Characteristic features of triaxial curves, computed the same way for lab and simulation.

Every function here takes a *curve* in the common schema of :mod:`lammps_triax.lab.kfsdb`:
a DataFrame with ``eps_a`` (axial strain, fraction, compression positive), ``eps_v``
(volumetric strain, fraction, > 0 = contraction), ``q_kPa``, ``p_kPa`` (effective), and
optionally ``u_kPa`` and ``e``; rows in loading order.  Lab curves come from
:class:`~lammps_triax.lab.kfsdb.LabDatabase`; simulated ones from a run's ``history.csv``
through :func:`curve_from_history`.  The first row is the reference state (q0, p0, eps_a0):
at the start of shearing.

Strains inside the features are fractions (0.001 = 0.1 %), stresses kPa, moduli MPa,
angles degrees.  Nothing is smoothed; derivatives use a windowed least-squares slope.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd

from lammps_triax.model.invariants import friction_angle_deg  # noqa: F401 - re-exported: features use it

#: the columns a curve needs from a history (lammps_triax.lammps.plan.HISTORY_COLUMNS has them all)
CURVE_NEEDS = ("stage", "eps_a", "eps_v", "p_kPa", "q_kPa")


# ----------------------------------------------------------------------------- adapters
def curve_from_history(df: pd.DataFrame, stage: str | Sequence[str],
                       rezero: bool = True) -> pd.DataFrame:
    """Rows of one stage of a simulation ``history.csv`` as a curve in the common schema.

    ``stage`` is a stage name (``"drained"``, ``"undrained"``, ``"cyclic"``, ...) or a list of
    names. With ``rezero`` the strains are counted from the stage's first row,
    ``eps_a <- eps_a - eps_a[0]`` and ``eps_v <- eps_v - eps_v[0]``, as the lab strains
    start at zero at the start of shearing (history strains include the consolidation).
    There is no pore pressure in a simulation: ``u_kPa`` is NaN.
    """
    missing = [c for c in CURVE_NEEDS if c not in df.columns]
    if missing:
        raise KeyError(f"history lacks column(s) {missing}; a curve needs {', '.join(CURVE_NEEDS)}")
    names = [stage] if isinstance(stage, str) else list(stage)
    sel = df[df["stage"].isin(names)]
    if sel.empty:
        have = ", ".join(map(str, pd.unique(df["stage"])))
        raise ValueError(f"no rows of stage {names} in the history (stages there: {have})")
    if "step" in sel.columns:
        sel = sel.sort_values("step", kind="stable")
    eps_a = sel["eps_a"].to_numpy(float)
    eps_v = sel["eps_v"].to_numpy(float)
    if rezero:
        eps_a, eps_v = eps_a - eps_a[0], eps_v - eps_v[0]
    return pd.DataFrame({"eps_a": eps_a, "eps_v": eps_v,
                         "q_kPa": sel["q_kPa"].to_numpy(float),
                         "p_kPa": sel["p_kPa"].to_numpy(float),
                         "u_kPa": np.full(len(sel), np.nan),
                         "e": sel["e"].to_numpy(float) if "e" in sel else np.nan})


# ----------------------------------------------------------------------------- helpers
def first_crossing(x: np.ndarray, y: np.ndarray, x_target: float) -> float:
    """y where x first reaches ``x_target`` (linear between the two rows); NaN if never."""
    hit = np.flatnonzero(x >= x_target)
    if hit.size == 0:
        return float("nan")
    k = int(hit[0])
    if k == 0 or x[k] == x[k - 1]:
        return float(y[k])
    return float(y[k - 1] + (y[k] - y[k - 1]) * (x_target - x[k - 1]) / (x[k] - x[k - 1]))


def local_slope(x: np.ndarray, y: np.ndarray, half_width: float) -> np.ndarray:
    """Windowed least-squares slope dy/dx at every row.

    ``s_i = sum_j (x_j - xm)(y_j - ym) / sum_j (x_j - xm)^2`` over the rows j with
    ``|x_j - x_i| <= half_width`` (xm, ym their means); NaN where fewer than 3 rows.
    """
    out = np.full(len(x), np.nan)
    order = np.argsort(x, kind="stable")
    xs, ys = x[order], y[order]
    lo = np.searchsorted(xs, xs - half_width, "left")
    hi = np.searchsorted(xs, xs + half_width, "right")
    for j in range(len(xs)):
        a, b = lo[j], hi[j]
        if b - a >= 3:
            xx = xs[a:b] - xs[a:b].mean()
            den = float(xx @ xx)
            if den > 0:
                out[order[j]] = float(xx @ (ys[a:b] - ys[a:b].mean())) / den
    return out


def _col(curve: pd.DataFrame, name: str) -> np.ndarray:
    return curve[name].to_numpy(float)


# ----------------------------------------------------------------------------- drained
def secant_modulus_MPa(curve: pd.DataFrame, eps: float) -> float:
    """Secant Young's modulus at axial strain ``eps`` (fraction), in MPa.

    ``E_sec(eps) = (q(eps) - q0) / (eps - eps_a0) / 1000``, q(eps) linearly interpolated
    at the first row pair that crosses eps; (eps_a0, q0) = first row. E01 = E_sec(0.001).
    """
    ea, q = _col(curve, "eps_a"), _col(curve, "q_kPa")
    return (first_crossing(ea, q, eps) - q[0]) / (eps - ea[0]) / 1000.0


@dataclass
class DrainedFeatures:
    """Features of a drained triaxial compression curve (see :func:`drained_features`)."""

    q0_kPa: float
    p0_kPa: float
    E01_MPa: float
    E50_MPa: float
    eps_a_at_q50: float
    q_peak_kPa: float
    eps_a_at_q_peak: float
    p_at_q_peak_kPa: float
    eta_peak: float
    eps_a_at_eta_peak: float
    phi_peak_deg: float
    eta_cs: float
    phi_cs_deg: float
    dil_min: float
    eps_a_at_dil_min: float
    dil_end: float
    eps_v_max: float
    eps_a_at_eps_v_max: float
    eps_v_end: float
    q_end_kPa: float
    p_end_kPa: float
    e_end: float
    eps_a_end: float

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


def drained_features(curve: pd.DataFrame, e01_strain: float = 0.001,
                     dil_half_width: float = 0.0025, tail_strain: float = 0.02) -> DrainedFeatures:
    """Features of a drained compression curve.

    * ``E01_MPa`` = :func:`secant_modulus_MPa` at ``e01_strain`` (0.1 %).
    * ``E50_MPa = (q_peak/2 - q0) / (eps_50 - eps_a0) / 1000``, eps_50 the first crossing
      of q = q_peak/2 before the peak.
    * ``q_peak_kPa`` = max q, with its eps_a and p; ``eta_peak`` = max q/p and
      ``phi_peak_deg`` = :func:`friction_angle_deg` (eta_peak).
    * ``eta_cs`` = mean of q/p over the last ``tail_strain`` of axial strain
      (``eps_a >= eps_a_end - tail_strain``), ``phi_cs_deg`` its friction angle: the
      critical-state estimate.
    * ``dil_min`` = min of :func:`local_slope` (eps_a, eps_v, ``dil_half_width``): the most
      dilative rate d eps_v / d eps_a (< 0 = dilation); ``dil_end`` = least-squares slope of
      eps_v(eps_a) over the tail (about 0 at critical state).
    * ``eps_v_max`` = max eps_v (largest contraction, where contraction turns into dilation);
      ``eps_v_end``, ``q_end_kPa``, ``p_end_kPa``, ``e_end``: last row.
    """
    ea, ev, q, p = (_col(curve, c) for c in ("eps_a", "eps_v", "q_kPa", "p_kPa"))
    e = _col(curve, "e") if "e" in curve else np.full(len(ea), np.nan)
    eta = q / p
    ipk, ieta = int(np.argmax(q)), int(np.argmax(eta))
    q50 = 0.5 * q[ipk]
    eps50 = first_crossing(q[: ipk + 1], ea[: ipk + 1], q50)
    tail = ea >= ea[-1] - tail_strain
    eta_cs = float(np.mean(eta[tail]))
    s = local_slope(ea, ev, dil_half_width)
    jd = int(np.nanargmin(s)) if np.any(np.isfinite(s)) else 0
    dil_end = float(np.polyfit(ea[tail], ev[tail], 1)[0]) if tail.sum() >= 2 else float("nan")
    jv = int(np.argmax(ev))
    return DrainedFeatures(
        q0_kPa=q[0], p0_kPa=p[0],
        E01_MPa=secant_modulus_MPa(curve, e01_strain),
        E50_MPa=(q50 - q[0]) / (eps50 - ea[0]) / 1000.0, eps_a_at_q50=eps50,
        q_peak_kPa=q[ipk], eps_a_at_q_peak=ea[ipk], p_at_q_peak_kPa=p[ipk],
        eta_peak=eta[ieta], eps_a_at_eta_peak=ea[ieta], phi_peak_deg=friction_angle_deg(eta[ieta]),
        eta_cs=eta_cs, phi_cs_deg=friction_angle_deg(eta_cs),
        dil_min=float(s[jd]), eps_a_at_dil_min=ea[jd], dil_end=dil_end,
        eps_v_max=ev[jv], eps_a_at_eps_v_max=ea[jv], eps_v_end=ev[-1],
        q_end_kPa=q[-1], p_end_kPa=p[-1], e_end=e[-1], eps_a_end=ea[-1])


# ----------------------------------------------------------------------------- undrained
def _strain_label(eps: float) -> str:
    return f"{100 * eps:g}pct".replace(".", "p")


@dataclass
class UndrainedFeatures:
    """Features of an undrained curve (see :func:`undrained_features`)."""

    mode: str
    q0_kPa: float
    p0_kPa: float
    p_min_kPa: float
    q_at_p_min_kPa: float
    eps_a_at_p_min: float
    eta_at_p_min: float
    q_instability_kPa: float
    eps_a_at_q_instability: float
    q_peak_kPa: float
    eps_a_at_q_peak: float
    q_end_kPa: float
    p_end_kPa: float
    eta_end: float
    phi_end_deg: float
    eps_a_end: float
    at_strain: dict[float, tuple[float, float]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, float]:
        """Flat dict of the numeric features; ``at_strain`` becomes ``q_at_1pct_kPa``, ...."""
        d = {k: float(v) for k, v in asdict(self).items() if k not in ("mode", "at_strain")}
        for eps, (qv, pv) in self.at_strain.items():
            d[f"q_at_{_strain_label(eps)}_kPa"] = float(qv)
            d[f"p_at_{_strain_label(eps)}_kPa"] = float(pv)
        return d


def undrained_features(curve: pd.DataFrame,
                       strains: Sequence[float] = (0.005, 0.01, 0.02, 0.05)) -> UndrainedFeatures:
    """Features of an undrained (constant-volume) curve; extension curves (eps_a < 0) too.

    * ``p_min_kPa`` = min p' (quasi-steady state of loose / phase transformation of denser
      samples) with q, eps_a and eta = q/p there.
    * ``q_instability_kPa`` = the q of largest |q| among the rows up to p_min (signed): the
      undrained instability peak of loose samples.
    * ``q_peak_kPa`` = the q of largest |q| (signed) over the whole curve.
    * ``at_strain``: (q, p) where |eps_a| first reaches each of ``strains`` (NaN beyond the end).
    * End state (last row): ``q_end_kPa``, ``p_end_kPa``, ``eta_end``, ``phi_end_deg``
      (compression or extension formula of :func:`friction_angle_deg`).
    """
    ea, q, p = (_col(curve, c) for c in ("eps_a", "q_kPa", "p_kPa"))
    mode = "compression" if ea[int(np.argmax(np.abs(ea)))] >= 0 else "extension"
    i = int(np.argmin(p))
    ipre = int(np.argmax(np.abs(q[: i + 1])))
    ipk = int(np.argmax(np.abs(q)))
    aea = np.abs(ea)
    at = {float(s): (first_crossing(aea, q, abs(s)), first_crossing(aea, p, abs(s))) for s in strains}
    eta_end = q[-1] / p[-1]
    return UndrainedFeatures(
        mode=mode, q0_kPa=q[0], p0_kPa=p[0],
        p_min_kPa=p[i], q_at_p_min_kPa=q[i], eps_a_at_p_min=ea[i], eta_at_p_min=q[i] / p[i],
        q_instability_kPa=q[ipre], eps_a_at_q_instability=ea[ipre],
        q_peak_kPa=q[ipk], eps_a_at_q_peak=ea[ipk],
        q_end_kPa=q[-1], p_end_kPa=p[-1], eta_end=eta_end,
        phi_end_deg=friction_angle_deg(eta_end, mode), eps_a_end=ea[-1], at_strain=at)


def extract_features(curve: pd.DataFrame, kind: str, **kwargs) -> dict[str, float]:
    """Flat feature dict of a ``"drained"`` or ``"undrained"`` curve (kwargs go through)."""
    if kind == "drained":
        return drained_features(curve, **kwargs).as_dict()
    if kind == "undrained":
        return undrained_features(curve, **kwargs).as_dict()
    raise ValueError(f"kind must be 'drained' or 'undrained', not {kind!r}")


# ----------------------------------------------------------------------------- curve errors
@dataclass
class CurveErrors:
    """Normalised RMS differences between a simulated and a lab curve (see :func:`curve_errors`).

    Fields that do not apply to the kind are NaN.
    """

    kind: str
    eps_lo: float
    eps_hi: float
    n_grid: int
    q_nrmse: float = float("nan")
    eps_v_nrmse: float = float("nan")
    p_nrmse: float = float("nan")
    path_nrmse: float = float("nan")

    def as_dict(self) -> dict[str, float]:
        """The errors that apply to this kind."""
        names = ("q_nrmse", "eps_v_nrmse") if self.kind == "drained" else \
            ("p_nrmse", "q_nrmse", "path_nrmse")
        return {k: float(getattr(self, k)) for k in names}


def _resample(x: np.ndarray, y: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """y(grid) by linear interpolation after sorting by x and averaging repeated x values."""
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    xu, inv = np.unique(x, return_inverse=True)
    yu = np.bincount(inv, weights=y) / np.bincount(inv)
    return np.interp(grid, xu, yu)


def _nrmse(a: np.ndarray, b_ref: np.ndarray) -> float:
    """``sqrt(mean((a - b)^2)) / (max b - min b)``, b the reference (lab) values."""
    rng = float(np.ptp(b_ref))
    return float(np.sqrt(np.mean((a - b_ref) ** 2)) / rng) if rng > 0 else float("nan")


def path_by_arc_length(p: np.ndarray, q: np.ndarray, n: int) -> np.ndarray:
    """n points equally spaced in arc length along the polyline (p, q): array (n, 2).

    ``s_k = sum_{j<=k} |(p_j, q_j) - (p_{j-1}, q_{j-1})|``, resampled at ``s = L i/(n-1)``.
    """
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(p), np.diff(q)))])
    if s[-1] <= 0:
        return np.column_stack([np.full(n, p[0]), np.full(n, q[0])])
    t = np.linspace(0.0, s[-1], n)
    keep = np.concatenate([[True], np.diff(s) > 0])
    return np.column_stack([np.interp(t, s[keep], p[keep]), np.interp(t, s[keep], q[keep])])


def curve_errors(sim: pd.DataFrame, lab: pd.DataFrame, kind: str, n_grid: int = 201) -> CurveErrors:
    """Normalised RMSE of a simulated against a lab curve on their common strain range.

    Both curves are resampled at ``n_grid`` axial strains between the larger of their start
    strains and the smaller of their end strains (in the loading direction of the lab curve;
    rows sorted by strain, repeated strains averaged). Each error is normalised by the lab
    curve's range on that grid, ``NRMSE(y) = sqrt(mean((y_sim - y_lab)^2)) / (max y_lab - min y_lab)``:

    * drained: ``q_nrmse`` of q(eps_a) and ``eps_v_nrmse`` of eps_v(eps_a);
    * undrained: ``p_nrmse``, ``q_nrmse`` and ``path_nrmse``, the error of the effective stress
      path: both (p, q) paths over the common strain range are resampled at ``n_grid`` points
      equally spaced in arc length (:func:`path_by_arc_length`), and
      ``path_nrmse = sqrt(mean_k |P_sim,k - P_lab,k|^2) / hypot(range p_lab, range q_lab)``.
      It compares path shapes irrespective of the strain at which points are reached.
    """
    if kind not in ("drained", "undrained"):
        raise ValueError(f"kind must be 'drained' or 'undrained', not {kind!r}")
    ea_lab = _col(lab, "eps_a")
    sign = 1.0 if ea_lab[int(np.argmax(np.abs(ea_lab)))] >= 0 else -1.0
    x_lab, x_sim = sign * ea_lab, sign * _col(sim, "eps_a")
    lo = max(np.nanmin(x_lab), np.nanmin(x_sim))
    hi = min(np.nanmax(x_lab), np.nanmax(x_sim))
    if not hi > lo:
        raise ValueError("the simulated and lab curves have no common strain range")
    grid = np.linspace(lo, hi, n_grid)
    out = CurveErrors(kind=kind, eps_lo=sign * lo, eps_hi=sign * hi, n_grid=n_grid)
    res = {c: (_resample(x_sim, _col(sim, c), grid), _resample(x_lab, _col(lab, c), grid))
           for c in (("q_kPa", "eps_v") if kind == "drained" else ("q_kPa", "p_kPa"))}
    out.q_nrmse = _nrmse(*res["q_kPa"])
    if kind == "drained":
        out.eps_v_nrmse = _nrmse(*res["eps_v"])
        return out
    out.p_nrmse = _nrmse(*res["p_kPa"])
    (p_s, p_l), (q_s, q_l) = res["p_kPa"], res["q_kPa"]
    diag = float(np.hypot(np.ptp(p_l), np.ptp(q_l)))
    d = path_by_arc_length(p_s, q_s, n_grid) - path_by_arc_length(p_l, q_l, n_grid)
    out.path_nrmse = float(np.sqrt(np.mean(np.sum(d ** 2, axis=1))) / diag) if diag > 0 else float("nan")
    return out


# ----------------------------------------------------------------------------- trends
@dataclass
class LinearFit:
    """Least-squares line y = intercept + slope x with standard errors."""

    slope: float
    slope_se: float
    intercept: float
    intercept_se: float
    r2: float
    n: int


def linear_fit(x: Sequence[float], y: Sequence[float]) -> LinearFit:
    """Ordinary least squares ``y = a + b x``.

    ``b = Sxy / Sxx``, ``a = ym - b xm``, ``se(b) = sqrt(SSres / (n - 2) / Sxx)``,
    ``se(a) = se(b) sqrt(sum x^2 / n)``, ``R^2 = 1 - SSres / SStot`` (Sxx, Sxy about the means).
    Standard errors are NaN for n <= 2.
    """
    xa, ya = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(xa) & np.isfinite(ya)
    xa, ya = xa[ok], ya[ok]
    n = len(xa)
    if n < 2:
        raise ValueError("need at least 2 finite points for a line")
    xm, ym = xa.mean(), ya.mean()
    sxx = float(((xa - xm) ** 2).sum())
    b = float(((xa - xm) * (ya - ym)).sum()) / sxx
    a = float(ym - b * xm)
    ss_res = float(((ya - a - b * xa) ** 2).sum())
    ss_tot = float(((ya - ym) ** 2).sum())
    se_b = math.sqrt(ss_res / (n - 2) / sxx) if n > 2 else float("nan")
    se_a = se_b * math.sqrt(float((xa ** 2).sum()) / n) if n > 2 else float("nan")
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else float("nan")
    return LinearFit(slope=b, slope_se=se_b, intercept=a, intercept_se=se_a, r2=r2, n=n)


@dataclass
class PowerLawFit:
    """E = E_ref (p0 / p_ref)^n fitted in log-log space."""

    n: float
    n_se: float
    E_ref: float
    p_ref_kPa: float
    r2: float
    n_tests: int


def stiffness_exponent(p0_kPa: Sequence[float], E: Sequence[float],
                       p_ref_kPa: float = 100.0) -> PowerLawFit:
    """Stiffness exponent n of ``E = E_ref (p0 / p_ref)^n`` across tests.

    Least squares on ``ln E = ln E_ref + n ln(p0 / p_ref)`` (:func:`linear_fit`); ``n_se`` is
    the slope's standard error, ``E_ref`` in the units of E.
    """
    f = linear_fit(np.log(np.asarray(p0_kPa, float) / p_ref_kPa), np.log(np.asarray(E, float)))
    return PowerLawFit(n=f.slope, n_se=f.slope_se, E_ref=math.exp(f.intercept),
                       p_ref_kPa=p_ref_kPa, r2=f.r2, n_tests=f.n)


def friction_density_trend(ID: Sequence[float], phi_deg: Sequence[float]) -> LinearFit:
    """Slope of the peak friction angle against relative density, ``phi = phi_0 + k ID``.

    :func:`linear_fit` of phi (degrees) on ID (0...1): ``slope`` = k in degrees per unit ID,
    ``intercept`` = phi at ID = 0.
    """
    return linear_fit(ID, phi_deg)
