"""Features of triaxial curves: analytic curves, the history adapter, curve errors, trends,
and agreement with the database's own characteristics.csv / stiffness_exponents.csv."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import optimize, stats

from lammps_triax.discrepancy import (curve_errors, curve_from_history, drained_features,
                                      extract_features, friction_angle_deg,
                                      friction_density_trend, linear_fit, secant_modulus_MPa,
                                      stiffness_exponent, undrained_features)
from lammps_triax.lab import LabDatabase, LabDataMissing

P0 = 200.0


def drained_curve(eps: np.ndarray, q: np.ndarray, eps_v: np.ndarray) -> pd.DataFrame:
    """Drained curve at constant cell pressure: p = p0 + (q - q0)/3."""
    return pd.DataFrame({"eps_a": eps, "eps_v": eps_v, "q_kPa": q, "p_kPa": P0 + (q - q[0]) / 3,
                         "u_kPa": np.nan, "e": 0.8 - 1.8 * eps_v})


# ------------------------------------------------------------------ analytic drained curves
A, B = 1e-5, 2e-3            # hyperbola q = eps / (A + B eps): E_initial 100 MPa, q_ult 500 kPa
EPS = np.sort(np.concatenate([[0.0], np.geomspace(1.3e-5, 0.1, 3000)]))   # 0.001 not a node


def hyperbola(eps):
    return eps / (A + B * eps)


def test_e01_and_e50_of_hyperbola():
    q0 = 2.0
    f = drained_features(drained_curve(EPS, q0 + hyperbola(EPS), np.zeros_like(EPS)))
    # E01 = (q(0.001) - q0) / 0.001 = 1 / (A + 0.001 B)  [kPa] -> MPa
    assert f.E01_MPa == pytest.approx(1 / (A + 1e-3 * B) / 1000, rel=1e-4)
    assert f.q_peak_kPa == pytest.approx(q0 + hyperbola(0.1))         # monotonic: peak at end
    assert f.eps_a_at_q_peak == pytest.approx(0.1)
    # q0 = 0: q50 = q_peak/2 reached at eps50 = A q50 / (1 - B q50), E50 = q50 / eps50
    g = drained_features(drained_curve(EPS, hyperbola(EPS), np.zeros_like(EPS)))
    q50 = hyperbola(0.1) / 2
    assert g.eps_a_at_q50 == pytest.approx(A * q50 / (1 - B * q50), rel=1e-4)
    assert g.E50_MPa == pytest.approx((1 - B * q50) / A / 1000, rel=1e-4)
    assert secant_modulus_MPa(drained_curve(EPS, hyperbola(EPS), 0 * EPS), 0.01) == \
        pytest.approx(1 / (A + 0.01 * B) / 1000, rel=1e-4)


def test_peak_softening_curve_and_friction_angles():
    qp, ep = 600.0, 0.03                       # q = qp (eps/ep) exp(1 - eps/ep): peak at ep
    eps = np.linspace(0, 0.3, 6001)
    q = qp * (eps / ep) * np.exp(1 - eps / ep) + 300 * (1 - np.exp(-eps / 0.05))
    f = drained_features(drained_curve(eps, q, np.zeros_like(eps)))
    ipk = np.argmax(q)
    assert f.q_peak_kPa == pytest.approx(q[ipk]) and f.eps_a_at_q_peak == pytest.approx(eps[ipk])
    eta = q[ipk] / (P0 + q[ipk] / 3)
    assert f.eta_peak == pytest.approx(eta)
    assert f.phi_peak_deg == pytest.approx(math.degrees(math.asin(3 * eta / (6 + eta))))
    tail = eps >= 0.28
    assert f.eta_cs == pytest.approx(np.mean(q[tail] / (P0 + q[tail] / 3)))
    assert f.phi_cs_deg < f.phi_peak_deg


def test_friction_angle_formulae():
    s = math.sin(math.radians(30))
    assert friction_angle_deg(6 * s / (3 - s)) == pytest.approx(30.0)                 # M_c = 1.2
    assert friction_angle_deg(-6 * s / (3 + s), "extension") == pytest.approx(30.0)   # M_e = 0.857
    assert math.isnan(friction_angle_deg(3.5)) and math.isnan(friction_angle_deg(-1.6, "extension"))
    with pytest.raises(ValueError):
        friction_angle_deg(1.0, "simple shear")


def test_dilatancy_of_piecewise_linear_eps_v():
    eps = np.linspace(0, 0.2, 2001)
    e1, alpha, beta = 0.02, 0.3, 0.5           # contraction at 0.3, then dilation at rate 0.5
    ev = np.where(eps < e1, alpha * eps, alpha * e1 - beta * (eps - e1))
    f = drained_features(drained_curve(eps, hyperbola(eps), ev))
    assert f.dil_min == pytest.approx(-beta, rel=1e-9)
    assert f.dil_end == pytest.approx(-beta, rel=1e-9)
    assert f.eps_v_max == pytest.approx(alpha * e1, rel=1e-3)
    assert f.eps_a_at_eps_v_max == pytest.approx(e1, abs=2e-4)
    assert f.eps_v_end == pytest.approx(alpha * e1 - beta * (0.2 - e1))
    assert f.eps_a_at_dil_min > e1


# ------------------------------------------------------------------ analytic undrained curve
def undrained_curve(eps, sign=1.0):
    """p dips to p0 - 120 at 4 %; q has an instability hump (150 kPa at 1 %) and a late rise."""
    p = P0 - 120 * (eps / 0.04) * np.exp(1 - eps / 0.04) + 2000 * np.clip(eps - 0.04, 0, None) ** 2
    q = 150 * (eps / 0.01) * np.exp(1 - eps / 0.01) + 4000 * np.clip(eps - 0.04, 0, None)
    return pd.DataFrame({"eps_a": sign * eps, "eps_v": 0.0, "q_kPa": sign * q, "p_kPa": p,
                         "u_kPa": np.nan, "e": 0.9})


def test_undrained_features_analytic():
    eps = np.linspace(0, 0.2, 8001)
    c = undrained_curve(eps)
    f = undrained_features(c, strains=(0.01, 0.05, 0.5))
    q, p = c["q_kPa"].to_numpy(), c["p_kPa"].to_numpy()
    i = np.argmin(p)
    assert f.mode == "compression"
    assert f.p_min_kPa == pytest.approx(p[i]) and f.eps_a_at_p_min == pytest.approx(eps[i])
    assert f.eps_a_at_p_min == pytest.approx(0.04, abs=1e-3)
    assert f.q_at_p_min_kPa == pytest.approx(q[i])
    assert f.q_instability_kPa == pytest.approx(150.0, rel=1e-4)
    assert f.eps_a_at_q_instability == pytest.approx(0.01, abs=5e-5)
    assert f.q_peak_kPa == pytest.approx(q[-1]) and f.q_end_kPa == pytest.approx(q[-1])
    assert f.at_strain[0.01] == pytest.approx((150.0, np.interp(0.01, eps, p)), rel=1e-4)
    assert np.isnan(f.at_strain[0.5][0])                           # beyond the end
    d = f.as_dict()
    assert d["q_at_1pct_kPa"] == pytest.approx(150.0, rel=1e-4) and "p_at_5pct_kPa" in d


def test_undrained_extension_mirrors_compression():
    eps = np.linspace(0, 0.2, 4001)
    fc = undrained_features(undrained_curve(eps)).as_dict()
    fe_obj = undrained_features(undrained_curve(eps, sign=-1.0))
    fe = fe_obj.as_dict()
    assert fe_obj.mode == "extension"
    for k in ("p_min_kPa", "p_end_kPa"):
        assert fe[k] == pytest.approx(fc[k])
    assert fe["eta_end"] == pytest.approx(-fc["eta_end"])
    assert math.isnan(fe["phi_end_deg"])             # |eta_end| > 1.5: no extension angle
    for k in ("q_instability_kPa", "q_peak_kPa", "eps_a_at_p_min", "q_at_1pct_kPa"):
        assert fe[k] == pytest.approx(-fc[k])


# ------------------------------------------------------------------ history adapter
def history_from_curve(c: pd.DataFrame, stage: str, eps_a0=0.004, eps_v0=0.006) -> pd.DataFrame:
    """A history.csv-like table: an isotropic stage, then ``c`` as the shear stage, with the
    strains offset by what the consolidation left."""
    n = len(c)
    iso = pd.DataFrame({"step": np.arange(5), "time_s": np.arange(5) * 1e-3, "stage": "isotropic",
                        "eps_a": np.linspace(0, eps_a0, 5), "eps_v": np.linspace(0, eps_v0, 5),
                        "e": 0.9, "p_kPa": np.linspace(10, P0, 5), "q_kPa": 0.0})
    sh = pd.DataFrame({"step": 5 + np.arange(n), "time_s": (5 + np.arange(n)) * 1e-3, "stage": stage,
                       "eps_a": c["eps_a"].to_numpy() + eps_a0,
                       "eps_v": np.nan_to_num(c["eps_v"].to_numpy()) + eps_v0,
                       "e": c["e"].to_numpy(), "p_kPa": c["p_kPa"].to_numpy(),
                       "q_kPa": c["q_kPa"].to_numpy()})
    h = pd.concat([iso, sh], ignore_index=True)
    for col in ("sxx_kPa", "syy_kPa", "szz_kPa", "Z", "I"):
        h[col] = 0.0
    return h.sample(frac=1.0, random_state=0)                     # rows out of order on purpose


def test_curve_from_history_rezeroes_and_selects_stage():
    eps = np.linspace(0, 0.1, 501)
    lab = drained_curve(eps, hyperbola(eps), 0.1 * eps)
    c = curve_from_history(history_from_curve(lab, "drained"), "drained")
    assert list(c.columns) == ["eps_a", "eps_v", "q_kPa", "p_kPa", "u_kPa", "e"]
    np.testing.assert_allclose(c["eps_a"], eps, atol=1e-15)
    np.testing.assert_allclose(c["eps_v"], 0.1 * eps, atol=1e-15)
    assert c["u_kPa"].isna().all()
    raw = curve_from_history(history_from_curve(lab, "drained"), ["drained"], rezero=False)
    assert raw["eps_a"].iloc[0] == pytest.approx(0.004)
    with pytest.raises(ValueError, match="isotropic"):
        curve_from_history(history_from_curve(lab, "drained"), "undrained")
    with pytest.raises(KeyError, match="eps_v"):
        curve_from_history(history_from_curve(lab, "drained").drop(columns="eps_v"), "drained")


def test_features_identical_on_lab_curve_and_history(db):
    lab = db.load("TMD8").curve
    sim = curve_from_history(history_from_curve(lab, "drained"), "drained")
    a, b = extract_features(lab, "drained"), extract_features(sim, "drained")
    assert a.keys() == b.keys()
    for k in a:
        assert b[k] == pytest.approx(a[k], rel=1e-9, abs=1e-12), k
    lab_u = db.load("TMU5").curve
    sim_u = curve_from_history(history_from_curve(lab_u, "undrained"), "undrained")
    a, b = extract_features(lab_u, "undrained"), extract_features(sim_u, "undrained")
    for k in a:
        assert b[k] == pytest.approx(a[k], rel=1e-9, abs=1e-12, nan_ok=True), k


# ------------------------------------------------------------------ curve errors
def test_curve_errors_drained():
    eps = np.linspace(0, 0.1, 1001)
    ev = 0.2 * eps - 3 * eps ** 2
    lab = drained_curve(eps, hyperbola(eps), ev)
    assert curve_errors(lab, lab, "drained").as_dict() == {"q_nrmse": 0.0, "eps_v_nrmse": 0.0}
    es = np.linspace(0, 0.08, 333)                               # other sampling, shorter run
    sim = drained_curve(es, 1.1 * hyperbola(es), 0.2 * es - 3 * es ** 2 + 1e-3)
    err = curve_errors(sim, lab, "drained", n_grid=201)
    assert (err.eps_lo, err.eps_hi) == (0.0, pytest.approx(0.08))
    g = np.linspace(0, 0.08, 201)
    q = hyperbola(g)
    assert err.q_nrmse == pytest.approx(np.sqrt(np.mean((0.1 * q) ** 2)) / np.ptp(q), rel=1e-3)
    evg = 0.2 * g - 3 * g ** 2
    assert err.eps_v_nrmse == pytest.approx(1e-3 / np.ptp(evg), rel=1e-3)


def test_curve_errors_undrained_path():
    eps = np.linspace(0, 0.2, 4001)
    lab = undrained_curve(eps)
    shifted = lab.assign(p_kPa=lab["p_kPa"] + 6.0, q_kPa=lab["q_kPa"] - 8.0)
    err = curve_errors(shifted, lab, "undrained")
    g = np.linspace(0, 0.2, 201)
    pl, ql = np.interp(g, eps, lab["p_kPa"]), np.interp(g, eps, lab["q_kPa"])
    assert err.p_nrmse == pytest.approx(6.0 / np.ptp(pl), rel=1e-9)
    assert err.q_nrmse == pytest.approx(8.0 / np.ptp(ql), rel=1e-9)
    # a translated path: every arc-length point moves by (6, -8) -> |shift| / diagonal
    assert err.path_nrmse == pytest.approx(10.0 / np.hypot(np.ptp(pl), np.ptp(ql)), rel=1e-6)
    # same path, reached at other strains: the path error is ~0, q(eps) error is not
    late = undrained_curve(0.2 * (eps / 0.2) ** 1.5).assign(eps_a=eps)
    err2 = curve_errors(late, lab, "undrained", n_grid=401)
    assert err2.path_nrmse < 5e-3 and err2.q_nrmse > 0.05
    with pytest.raises(ValueError, match="common strain"):
        curve_errors(undrained_curve(eps).assign(eps_a=eps + 1.0), lab, "undrained")


# ------------------------------------------------------------------ trends
def test_linear_fit_matches_scipy():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 1, 12)
    y = 30 + 8 * x + rng.normal(0, 0.5, 12)
    f, r = linear_fit(x, y), stats.linregress(x, y)
    assert (f.slope, f.intercept) == (pytest.approx(r.slope), pytest.approx(r.intercept))
    assert f.slope_se == pytest.approx(r.stderr) and f.intercept_se == pytest.approx(r.intercept_stderr)
    assert f.r2 == pytest.approx(r.rvalue ** 2) and f.n == 12


def test_stiffness_exponent_exact_power_law():
    p0 = np.array([50, 100, 200, 300, 400.0])
    fit = stiffness_exponent(p0, 40 * (p0 / 100) ** 0.62)
    assert fit.n == pytest.approx(0.62) and fit.E_ref == pytest.approx(40.0)
    assert fit.n_se == pytest.approx(0.0, abs=1e-12) and fit.n_tests == 5


# ------------------------------------------------------------------ against the database
@pytest.fixture(scope="module")
def db() -> LabDatabase:
    try:
        return LabDatabase()
    except LabDataMissing as exc:
        pytest.skip(f"KFS lab data not available: {exc}")


@pytest.fixture(scope="module")
def tmd_features(db) -> pd.DataFrame:
    rows = {}
    for tid in db.ids("TMD"):
        t = db.load(tid)
        rows[tid] = {**drained_features(t.curve).as_dict(), "p0": t.p0_kPa, "e0": t.e0, "ID0": t.ID0}
    return pd.DataFrame(rows).T


# characteristics.csv holds 6 significant figures: agreement to 1e-4 relative is required
# (the definitions are the same); phi_cs (tail mean) vs their phi_end (last row): 0.5 deg.
RTOL = 1e-4
DRAINED_MAP = {"E01_MPa": "E01_MPa", "E50_MPa": "E50_MPa", "q_peak_kPa": "q_peak_kPa",
               "phi_peak_deg": "phi_peak_deg", "dil_min": "dil_min", "dil_end": "dil_end",
               "q_end_kPa": "q_end_kPa", "e_end": "e_end"}


@pytest.mark.parametrize("tid", ["TMD8", "TMD13", "TMD23", "TMD1", "TMD20"])
def test_drained_features_match_characteristics(db, tmd_features, tid):
    c = db.characteristics().set_index("test_id").loc[tid]
    f = tmd_features.loc[tid]
    for ours, theirs in DRAINED_MAP.items():
        assert f[ours] == pytest.approx(c[theirs], rel=RTOL), ours
    assert f["eps_a_at_q_peak"] == pytest.approx(c["eps1_at_qpeak_pct"] / 100, rel=RTOL)
    assert f["eps_v_max"] == pytest.approx(c["epsv_max_pct"] / 100, rel=RTOL)
    assert f["eps_v_end"] == pytest.approx(c["epsv_end_pct"] / 100, rel=RTOL)
    assert f["phi_cs_deg"] == pytest.approx(c["phi_end_deg"], abs=0.5)


def test_all_tmd_moduli_match_characteristics(db, tmd_features):
    c = db.characteristics().set_index("test_id").loc[tmd_features.index]
    for col in ("E01_MPa", "E50_MPa", "q_peak_kPa"):
        np.testing.assert_allclose(tmd_features[col].astype(float), c[col], rtol=RTOL)


@pytest.mark.parametrize("tid", ["TMU2", "TMU5", "TMU6", "TMU8", "TMU-MT1", "TMU-AP2"])
def test_undrained_features_match_characteristics(db, tid):
    c = db.characteristics().set_index("test_id").loc[tid]
    f = undrained_features(db.load(tid).curve)
    assert f.mode == c["mode"]
    pairs = {"p_min_kPa": "p_min_kPa", "q_at_p_min_kPa": "q_at_pmin_kPa",
             "q_instability_kPa": "q_prepeak_kPa", "q_peak_kPa": "q_peak_kPa",
             "q_end_kPa": "q_end_kPa", "p_end_kPa": "p_end_kPa", "eta_end": "eta_end"}
    for ours, theirs in pairs.items():
        assert getattr(f, ours) == pytest.approx(c[theirs], rel=RTOL), ours
    assert f.eps_a_at_p_min == pytest.approx(c["eps1_at_pmin_pct"] / 100, rel=RTOL, abs=1e-9)


@pytest.mark.parametrize("group", ["loose", "medium", "dense"])
@pytest.mark.parametrize("modulus", ["E50", "E01"])
def test_stiffness_exponent_matches_database(db, tmd_features, group, modulus):
    t = db.tests().set_index("test_id")
    ids = [i for i in tmd_features.index if t.loc[i, "density_group"] == group]
    fit = stiffness_exponent(tmd_features.loc[ids, "p0"].astype(float),
                             tmd_features.loc[ids, f"{modulus}_MPa"].astype(float))
    ref = db.stiffness_exponents()
    row = ref[ref["group"].str.startswith(group) & (ref["modulus"] == modulus)].iloc[0]
    assert fit.n_tests == row["n_tests"]
    # stiffness_exponents.csv has 4 significant figures
    assert fit.n == pytest.approx(row["n"], abs=1e-3)
    assert fit.n_se == pytest.approx(row["n_se"], rel=2e-3)
    assert fit.E_ref == pytest.approx(row["E_ref_at_100kPa_MPa"], rel=1e-3)
    assert fit.r2 == pytest.approx(row["R2"], abs=1e-3)


def test_peak_friction_angle_rises_with_density(db, tmd_features):
    fit = friction_density_trend(tmd_features["ID0"].astype(float),
                                 tmd_features["phi_peak_deg"].astype(float))
    ref = np.polyfit(tmd_features["ID0"].astype(float), tmd_features["phi_peak_deg"].astype(float), 1)
    assert fit.slope == pytest.approx(ref[0]) and fit.intercept == pytest.approx(ref[1])
    assert fit.n == 25 and fit.slope > 3 * fit.slope_se > 0     # denser -> larger phi_peak


def test_e50_root_of_smooth_curve():
    """E50 against a root found independently (brentq) on a smooth peak curve."""
    qp, ep = 500.0, 0.04
    eps = np.linspace(0, 0.2, 20001)
    qf = lambda x: qp * (x / ep) * np.exp(1 - x / ep)  # noqa: E731
    f = drained_features(drained_curve(eps, qf(eps), np.zeros_like(eps)))
    e50 = optimize.brentq(lambda x: qf(x) - qp / 2, 1e-9, ep)
    assert f.E50_MPa == pytest.approx(qp / 2 / e50 / 1000, rel=1e-5)
