"""YADE cross-check: the contact-law mapping (pure Python) and, where ``yade`` is installed, the
law as the YADE binary applies it (two spheres) and a small periodic triaxial job."""
from __future__ import annotations

import json
import math
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

try:
    from lammps_triax.yade import mapping
    from lammps_triax.yade import yade_triax
except ImportError:  # not installed: run from the checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from lammps_triax.yade import mapping
    from lammps_triax.yade import yade_triax
from lammps_triax.model.contact import wall_normal_stiffness   # the one wall law, both codes (Ec, Ew, r)

SCRIPT = Path(mapping.__file__).with_name("yade_triax.py")
YADE = shutil.which("yade")
needs_yade = pytest.mark.skipif(YADE is None, reason="yade executable not found (apt-get install yade)")

MAT = {"Ec": 2e8, "nu_c": 0.3, "mu": 0.34, "beta": 0.05, "eta": 0.25, "rho": 2650.0}
REL = 1e-6


def rel(a, b):
    return abs(a - b) / max(abs(b), 1e-300)


# ----------------------------------------------------------------------------- pure mapping

def test_material_params():
    p = mapping.yade_material_params(**MAT)
    assert p["young"] == MAT["Ec"] and p["poisson"] == MAT["nu_c"]
    assert math.tan(p["frictionAngle"]) == pytest.approx(MAT["mu"], rel=1e-15)
    assert p["alphaKr"] == MAT["beta"] and p["etaRoll"] == MAT["eta"]
    assert p["alphaKtw"] == 0.0 and p["etaTwist"] == 0.0  # twisting off
    assert p["momentRotationLaw"] is True and p["isCohesive"] is False
    assert p["density"] == MAT["rho"]
    with pytest.raises(ValueError):
        mapping.yade_material_params(**{**MAT, "nu_c": 0.0})


@pytest.mark.parametrize("r1,r2", [(1e-3, 1e-3), (1e-3, 1.5e-3), (0.7e-3, 1.34e-3), (2e-4, 3e-3)])
def test_yade_ip2_gives_target_law(r1, r2):
    """Replaying YADE's Ip2 formulas with the mapped material gives the target kn, ks, kr,
    tan(phi) and ktw = 0; only the rolling cap differs, by 2 min(r1, r2)/(r1 + r2)."""
    m = mapping.yade_material_params(**MAT)
    y = mapping.yade_phys(m, r1, m, r2)
    t = mapping.target_law(MAT["Ec"], MAT["nu_c"], MAT["mu"], MAT["beta"], MAT["eta"], r1, r2)
    for k in ("kn", "ks", "kr", "tan_phi"):
        assert rel(y[k], t[k]) < 1e-14, k
    assert y["ktw"] == 0.0 and y["max_twist_pl"] == 0.0
    assert y["ks"] / y["kn"] == pytest.approx(0.3, rel=1e-14)
    assert y["kr"] == pytest.approx(MAT["beta"] * y["ks"] * r1 * r2, rel=1e-14)
    assert y["max_roll_pl"] == pytest.approx(MAT["eta"] * min(r1, r2), rel=1e-15)
    assert t["max_roll_pl"] == pytest.approx(MAT["eta"] * 0.5 * (r1 + r2), rel=1e-15)
    assert y["max_roll_pl"] / t["max_roll_pl"] == pytest.approx(
        mapping.native_roll_cap_ratio(r1, r2), rel=1e-14)


def test_native_roll_cap_error():
    assert mapping.native_roll_cap_error(1.0) == 0.0
    assert mapping.native_roll_cap_error(1.5) == pytest.approx(0.2)
    # study grading: 5 log-equal classes over d_max/d_min = Cu^2 (Cu = 1.5); class centres span
    # (Cu^2)^(4/5), neighbours (Cu^2)^(1/5)
    cu = 1.5
    assert mapping.native_roll_cap_error((cu**2) ** 0.8) == pytest.approx(0.3135, abs=1e-4)
    assert mapping.native_roll_cap_error((cu**2) ** 0.2) == pytest.approx(0.0809, abs=1e-4)
    with pytest.raises(ValueError):
        mapping.native_roll_cap_error(0.5)


def test_wall_params():
    w = mapping.yade_wall_params(MAT["Ec"], MAT["nu_c"], MAT["rho"], mu_wall=0.0)
    assert w["frictionAngle"] == 0.0 and w["momentRotationLaw"] is False
    r = 1e-3
    assert wall_normal_stiffness(MAT["Ec"], MAT["Ec"], r) == pytest.approx(MAT["Ec"] * r)
    assert wall_normal_stiffness(MAT["Ec"], 1e6 * MAT["Ec"], r) == pytest.approx(
        2 * MAT["Ec"] * r, rel=1e-5)
    # same number as Ip2's Kn with Da = Db = r
    y = mapping.yade_phys(mapping.yade_material_params(**MAT), r, w, r)
    assert y["kn"] == pytest.approx(wall_normal_stiffness(MAT["Ec"], w["young"], r), rel=1e-14)


# ----------------------------------------------------------------------------- pure job helpers

def test_d50_by_mass_matches_psd():
    from lammps_triax.model.psd import size_classes
    sc = size_classes(1000, d50=2e-3, cu=1.5, n_classes=5)
    radii = list(0.5 * sc.per_particle_diameters())
    assert yade_triax.d50_by_mass(radii) == pytest.approx(sc.d50_by_mass(), rel=1e-12)
    assert yade_triax.d50_by_mass([1e-3] * 7) == 2e-3


def test_inertial_number():
    assert yade_triax.inertial_number(0.08, 2e-3, 2650, 1e5) == pytest.approx(0.08 * 2e-3 * math.sqrt(0.0265))
    assert math.isnan(yade_triax.inertial_number(None, 2e-3, 2650, 1e5))
    assert math.isnan(yade_triax.inertial_number(0.08, 2e-3, 2650, 0.0))


def test_validate_job():
    base = {"cell": [1, 1, 1], "spheres": [[0, 0, 0, 0.1]], "material": MAT, "dt": 1e-6,
            "out_csv": "x.csv", "stage": {"kind": "drained", "p0_Pa": 1e5, "rate": 0.08,
                                          "eps_a_end": 0.05}}
    assert len(yade_triax.validate_job(base)) == 1
    for bad in ({"stage": {"kind": "shear"}},
                {"stage": {"kind": "drained", "p0_Pa": 1e5}},
                {"walls": {"lo": [0, 0, 0], "hi": [1, 1, 1]}},  # both cell and walls
                {"material": {"Ec": 1}},
                {"roll_cap": "max"}):
        with pytest.raises(ValueError):
            yade_triax.validate_job({**base, **bad})
    assert yade_triax.HISTORY_COLUMNS == ["step", "time_s", "stage", "eps_a", "eps_v", "e",
                                          "p_kPa", "q_kPa", "sxx_kPa", "syy_kPa", "szz_kPa",
                                          "Z", "I"]


# ----------------------------------------------------------------------------- YADE runs

def run_yade(job: dict, tmp_path: Path, name: str, timeout: int = 300):
    """Write ``job`` to tmp_path/name.json, run it in YADE, return the output CSV as pandas."""
    import pandas as pd
    job = {**job, "out_csv": f"{name}.csv"}
    (tmp_path / f"{name}.json").write_text(json.dumps(job))
    proc = subprocess.run([YADE, "-n", "-j1", "-x", str(SCRIPT), f"{name}.json"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads((tmp_path / f"{name}.summary.json").read_text())
    return pd.read_csv(tmp_path / f"{name}.csv"), summary


R1, R2 = 1.0e-3, 1.5e-3
D0 = R1 + R2 - 1.5e-6  # centre distance: overlap 1.5 um along x
DT = 1e-6


def two_sphere_job(motion, **extra):
    return {"spheres": [[0.0, 0.0, 0.0, R1], [D0, 0.0, 0.0, R2]], "material": MAT,
            "damping": 0.2, "dt": DT, "stage": {"kind": "two_sphere", "motion": motion}, **extra}


@needs_yade
@pytest.mark.yade
@pytest.mark.parametrize("roll_cap", ["mean_radius", "yade_min"])
def test_two_sphere_normal_and_rolling(tmp_path, roll_cap):
    """Pure rolling (r1 w1 = -r2 w2: no sliding at the contact) of an overlapping pair."""
    w2 = 20.0
    d, _ = run_yade(two_sphere_job({"ang_vel2": [0, 0, w2], "ang_vel1": [0, 0, -w2 * R2 / R1],
                                    "steps": 1000}, roll_cap=roll_cap), tmp_path, "roll")
    kn = 2 * MAT["Ec"] * R1 * R2 / (R1 + R2)
    ks = MAT["nu_c"] * kn
    kr = MAT["beta"] * ks * R1 * R2
    overlap = R1 + R2 - D0
    assert (d["kn"].apply(rel, args=(kn,)) < REL).all()
    assert (d["ks"] / d["kn"]).sub(0.3).abs().max() < 1e-12
    assert (d["kr"].apply(rel, args=(kr,)) < REL).all()
    assert (d["overlap"].apply(rel, args=(overlap,)) < 1e-9).all()
    assert (d["fn"].apply(rel, args=(kn * overlap,)) < REL).all()
    assert d["fs"].max() < 1e-12 * d["fn"].max()  # no sliding
    # moment vector along -z (sphere 2 turns +z relative to sphere 1); twisting is off
    assert d["mroll_x"].abs().max() == 0 and d["mroll_y"].abs().max() == 0
    arm = 0.5 * (R1 + R2) if roll_cap == "mean_radius" else min(R1, R2)
    cap = MAT["eta"] * arm * d["fn"]
    elastic = kr * d["theta_roll"] < cap * (1 - 1e-3)
    plastic = kr * d["theta_roll"] > cap * (1 + 1e-3)
    assert elastic.sum() > 100 and plastic.sum() > 100
    m = d["mroll_norm"]
    assert ((m[elastic] - kr * d["theta_roll"][elastic]).abs() / m[elastic] < REL).all()
    assert ((m[plastic] - cap[plastic]).abs() / cap[plastic] < REL).all()
    # the cap in force from step 2 on (Ip2's eta*min(r) in step 1, before the rewrite)
    assert (d["max_roll_pl"].iloc[1:].apply(rel, args=(MAT["eta"] * arm,)) < 1e-12).all()


@needs_yade
@pytest.mark.yade
@pytest.mark.parametrize("agr", [False, True])
def test_two_sphere_shear_stiffness(tmp_path, agr):
    """Sphere 2 slides tangentially (y) by 1e-7 m in 1000 steps: fs = ks u_s.

    With YADE's default avoidGranularRatcheting=True, Ig2_Sphere_Sphere_ScGeom6D multiplies
    the relative translational velocity by alpha = (r1 + r2)/(r1 + r2 - overlap)
    (ScGeom::getIncidentVel), so the shear spring sees alpha*u_s: the exact YADE result is
    fs = ks alpha u_s (alpha - 1 = 6e-4 here, far above the tolerance, so the test tells them
    apart).  With False it uses the contact-point velocities and fs = ks u_s.
    """
    v = 1e-4
    d, _ = run_yade(two_sphere_job({"vel2": [0, v, 0], "steps": 1000},
                                   avoid_granular_ratcheting=agr), tmp_path, "shear")
    assert (d["ks"] / d["kn"]).sub(0.3).abs().max() < 1e-12
    alpha = (R1 + R2) / (R1 + R2 - d["overlap"]) if agr else 1.0
    expected = d["ks"] * alpha * d["shear_disp"]
    assert ((d["fs"] - expected).abs() / expected < REL).all()
    assert (d["fs"] < MAT["mu"] * d["fn"]).all()  # stayed elastic
    assert d["mroll_norm"].max() == 0.0


@needs_yade
@pytest.mark.yade
def test_two_sphere_no_twisting(tmp_path):
    """Relative rotation about the contact normal: alphaKtw = 0 gives ktw = 0 and no moment."""
    d, _ = run_yade(two_sphere_job({"ang_vel2": [50.0, 0, 0], "steps": 200}), tmp_path, "twist")
    assert (d["ktw"] == 0.0).all() and (d["mtwist_norm"] == 0.0).all()
    assert (d["mroll_norm"] == 0.0).all() and d["fs"].max() < 1e-12 * d["fn"].max()
    assert (d["fn"].apply(rel, args=(2 * MAT["Ec"] * R1 * R2 / (R1 + R2) * (R1 + R2 - D0),))
            < REL).all()


@needs_yade
@pytest.mark.yade
def test_two_sphere_friction_cap(tmp_path):
    d, _ = run_yade(two_sphere_job({"vel2": [0, 5e-3, 0], "steps": 1000}), tmp_path, "slide")
    sliding = d["ks"] * d["shear_disp"] > 1.01 * MAT["mu"] * d["fn"]
    assert sliding.sum() > 500
    assert ((d["fs"][sliding] - MAT["mu"] * d["fn"][sliding]).abs()
            / (MAT["mu"] * d["fn"][sliding]) < REL).all()


def loose_grid(n=5, seed=7, r_lo=0.8e-3, r_hi=1.2e-3):
    """n^3 spheres on a jittered cubic grid without overlaps; returns (spheres, cell size)."""
    rng = random.Random(seed)
    sp = 2.05 * r_hi
    spheres = []
    for i in range(n):
        for j in range(n):
            for k in range(n):
                spheres.append([(i + 0.5) * sp + rng.uniform(-0.02, 0.02) * r_hi,
                                (j + 0.5) * sp + rng.uniform(-0.02, 0.02) * r_hi,
                                (k + 0.5) * sp + rng.uniform(-0.02, 0.02) * r_hi,
                                rng.uniform(r_lo, r_hi)])
    return spheres, n * sp


@needs_yade
@pytest.mark.yade
def test_periodic_isotropic_then_drained_and_undrained(tmp_path):
    """125 spheres: isotropic compression to 100 kPa (saved), then drained and undrained
    compression to 2 % from the saved state.  ~15 s on 2 cores."""
    spheres, L = loose_grid()
    m_min = MAT["rho"] * 4 / 3 * math.pi * 0.8e-3**3
    kn_max = 2 * MAT["Ec"] * (1.2e-3 / 2)
    dt = 0.25 * math.sqrt(m_min / kn_max)
    p0 = 1e5
    iso, s_iso = run_yade({"cell": [L, L, L], "spheres": spheres, "material": MAT, "damping": 0.2,
                           "dt": dt, "save_state": "iso.yade.gz",
                           "stage": {"kind": "isotropic", "p0_Pa": p0, "max_strain_rate": 2.0,
                                     "output_every": 2000, "max_steps": 400000, "tol": 0.01,
                                     "unbalanced": 0.01}}, tmp_path, "iso")
    assert list(iso.columns) == yade_triax.HISTORY_COLUMNS
    assert s_iso["stages"][0]["reason"] == "converged"
    last = iso.iloc[-1]
    for c in ("sxx_kPa", "syy_kPa", "szz_kPa"):
        assert abs(last[c] - 100.0) <= 1.0
    assert last["Z"] > 2.5 and 0.4 < last["e"] < 1.5

    rate, eps_end = 0.5, 0.02
    shear = {"p0_Pa": p0, "rate": rate, "eps_a_end": eps_end, "output_every": 500,
             "max_steps": 200000}
    dr, s_dr = run_yade({"load_state": "iso.yade.gz", "damping": 0.2, "dt": dt,
                         "stage": {"kind": "drained", **shear}}, tmp_path, "drained")
    assert list(dr.columns) == yade_triax.HISTORY_COLUMNS
    assert s_dr["stages"][0]["reason"] == "eps_a_end"
    assert (dr["stage"] == "drained").all() and dr["step"].is_monotonic_increasing
    # lateral stresses held within 2 % over the whole stage
    for c in ("sxx_kPa", "syy_kPa"):
        dev = (dr[c] - 100.0).abs() / 100.0
        assert dev.max() < 0.02, (c, dev.max())
    assert dr["eps_a"].iloc[0] == 0.0
    assert abs(dr["eps_a"].iloc[-1] - eps_end) < 2 * rate * dt  # stops within a step
    assert dr["q_kPa"].iloc[-1] > 50.0  # it did shear
    # column definitions
    r = dr.iloc[-1]
    assert r["p_kPa"] == pytest.approx((r["sxx_kPa"] + r["syy_kPa"] + r["szz_kPa"]) / 3, rel=1e-12)
    assert r["q_kPa"] == pytest.approx(r["szz_kPa"] - 0.5 * (r["sxx_kPa"] + r["syy_kPa"]), rel=1e-12)
    e0 = dr["e"].iloc[0]
    assert (1 + r["e"]) / (1 + e0) == pytest.approx(1 - r["eps_v"], rel=1e-12)
    d50 = yade_triax.d50_by_mass([s[3] for s in spheres])
    assert r["I"] == pytest.approx(rate * d50 * math.sqrt(MAT["rho"] / (r["p_kPa"] * 1e3)), rel=1e-9)

    un, s_un = run_yade({"load_state": "iso.yade.gz", "damping": 0.2, "dt": dt,
                         "stage": {"kind": "undrained", **shear}}, tmp_path, "undrained")
    assert s_un["stages"][0]["reason"] == "eps_a_end"
    assert un["eps_v"].abs().max() < 1e-6  # constant volume
    assert un["e"].sub(un["e"].iloc[0]).abs().max() < 1e-5
    assert un["p_kPa"].iloc[0] == pytest.approx(100.0, rel=0.01)
    assert abs(un["eps_a"].iloc[-1] - eps_end) < 2 * rate * dt
