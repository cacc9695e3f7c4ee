"""LAMMPS against YADE on the same problems: two spheres, a small periodic cluster, a sheared packing.

Independent reference: YADE 2023.02a (``yade_triax.py`` in a subprocess) with the mapped
CohFrictMat law; LAMMPS with the project's pair coefficients and kinematics.  Without ``yade``
the YADE tests are skipped (apt-get install -y yade); the LAMMPS-only checks still run.

* two spheres with prescribed motion: normal force, tangential force (elastic and at the
  Coulomb cap) and rolling moment (elastic and at the cap) agree to 1e-6;
* a 32-sphere periodic cluster whose cell is compressed affinely (massive spheres follow the
  cell): every contact's normal and tangential force agree to 1e-6 with numerics.remap =
  "affine"; with fix deform remap x the tangential forces are missing (the evidence for the
  default);
* a 250-sphere packing prepared in LAMMPS and sheared drained and undrained to 1 % in both codes
  from the same exported state: the issue's tolerances hold for "affine", not for remap x; the
  same between rigid walls.
"""
from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lammps_triax.lammps.mpi import lammps_module
from lammps_triax.model.contact import all_pairs
from lammps_triax.lammps.render import environment
from lammps_triax.yade import compare, harness, mapping
from conftest import fast_compress

YADE = shutil.which("yade")
needs_yade = pytest.mark.skipif(YADE is None, reason="yade executable not found (apt-get install -y yade)")
MAT = {"Ec": 2e8, "nu_c": 0.3, "mu": 0.34, "beta": 0.05, "eta": 0.25, "rho": 2650.0}
R1, R2 = 1.0e-3, 1.5e-3
D0 = R1 + R2 - 1.5e-6
DT = 1e-6
REL = 1e-6


def run_yade(job: dict, folder: Path, name: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    job = {**job, "out_csv": f"{name}.csv"}
    (folder / f"{name}.json").write_text(json.dumps(job))
    proc = subprocess.run([YADE, "-n", "-j1", "-x", str(harness.SCRIPT), f"{name}.json"], cwd=folder,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return folder / f"{name}.csv"


def lammps(cmds: list[str]):
    L = lammps_module().lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    L.commands_list(cmds)
    return L


def pair_coeffs(radii, mu=MAT["mu"]) -> str:
    pairs = all_pairs(list(radii), MAT["Ec"], MAT["nu_c"], mu, MAT["beta"], MAT["eta"])
    return str(environment().get_template("macros.j2").make_module({"ctx": {}}).pair_coeffs(pairs, mu))


def contacts(L, n):
    """(i, j) 0-based with i < j -> (fn, ft, mr) on sphere i, from compute pair/local (defined before
    the run): fx..fz normal, p1..p3 tangential force on patom1, p5..p7 rolling pseudo-force, p10..p12 branch."""
    lm = lammps_module()
    rows = L.extract_compute("cpl", lm.LMP_STYLE_LOCAL, lm.LMP_SIZE_ROWS)
    pl = np.array(L.numpy.extract_compute("cpl", lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_ARRAY)).reshape(rows, -1)
    pp = np.array(L.numpy.extract_compute("cpp", lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_ARRAY)).reshape(rows, 2).astype(int)
    rad = dict(zip(L.numpy.extract_atom("id")[:n].tolist(), L.numpy.extract_atom("radius")[:n].tolist()))
    out = {}
    for (a, b), r in zip(pp, pl):
        fn, ft, fr, br = r[0:3], r[3:6], r[6:9], r[9:12]
        reff = rad[a] * rad[b] / (rad[a] + rad[b])
        mr = reff * np.cross(br / np.linalg.norm(br), fr)
        i, j, s = (a - 1, b - 1, 1.0) if a < b else (b - 1, a - 1, -1.0)
        out[(i, j)] = (s * fn, s * ft, s * mr)
    return out


COMPUTES = ["compute cpl all pair/local fx fy fz p1 p2 p3 p5 p6 p7 p10 p11 p12 cutoff radius",
            "compute cpp all property/local patom1 patom2 cutoff radius"]


# ----------------------------------------------------------------------------- two spheres

def lammps_two_spheres(steps, vel2=(0, 0, 0), w1=(0, 0, 0), w2=(0, 0, 0)):
    """Sphere 1 at the origin, sphere 2 at (D0, 0, 0), motion prescribed (fix freeze keeps the
    velocities); per step k = 1..steps: (fn, |ft|, rolling moment on sphere 1)."""
    L = lammps(["units si", "atom_style sphere", "atom_modify map array", "boundary f f f", "comm_modify vel yes",
                "newton on", "region b block -0.02 0.02 -0.02 0.02 -0.02 0.02", "create_box 2 b",
                "create_atoms 1 single 0 0 0", f"create_atoms 2 single {D0!r} 0 0",
                f"set type 1 diameter {2 * R1!r}", f"set type 2 diameter {2 * R2!r}",
                f"set group all density {MAT['rho']}", "pair_style granular"])
    L.commands_string(pair_coeffs([R1, R2]))
    L.commands_list([f"timestep {DT!r}", "neighbor 1e-4 nsq", "fix nve all nve/sphere", "fix hold all freeze",
                     f"set atom 2 vx {vel2[0]!r} vy {vel2[1]!r} vz {vel2[2]!r}",
                     f"set atom 1 omega {w1[0]!r} {w1[1]!r} {w1[2]!r}", f"set atom 2 omega {w2[0]!r} {w2[1]!r} {w2[2]!r}",
                     *COMPUTES, "thermo_style custom step", "thermo 100000"])
    out = []
    for k in range(1, steps + 1):
        L.command("run 1" + (" pre no post no" if k > 1 else " post no"))
        fn, ft, mr = contacts(L, 2)[(0, 1)]
        out.append((np.linalg.norm(fn), np.linalg.norm(ft), mr))
    L.close()
    return out


def yade_two_spheres(tmp_path, name, steps, agr=True, **motion):
    job = {"spheres": [[0.0, 0.0, 0.0, R1], [D0, 0.0, 0.0, R2]], "material": MAT, "damping": 0.2, "dt": DT,
           "avoid_granular_ratcheting": agr, "stage": {"kind": "two_sphere", "motion": {**motion, "steps": steps}}}
    return pd.read_csv(run_yade(job, tmp_path, name))


def rel_err(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@needs_yade
def test_two_spheres_normal_force(tmp_path):
    """Approach along the line of centres: Fn = kn δ in both (LAMMPS' step k sees the positions
    YADE's step k + 1 sees: YADE computes the forces before it moves the spheres)."""
    n, v = 300, 1e-3
    lam = lammps_two_spheres(n, vel2=(-v, 0, 0))
    y = yade_two_spheres(tmp_path, "normal", n + 1, vel2=[-v, 0, 0])
    fl = np.array([r[0] for r in lam])
    assert rel_err(fl, y.fn.to_numpy()[1:]) < REL
    kn = mapping.target_law(MAT["Ec"], MAT["nu_c"], MAT["mu"], MAT["beta"], MAT["eta"], R1, R2)["kn"]
    assert fl[-1] == pytest.approx(kn * (R1 + R2 - D0 + n * v * DT), rel=1e-9)  # and the analytic value


@needs_yade
def test_two_spheres_rolling_moment_elastic_and_capped(tmp_path):
    """Pure rolling (r1 ω1 = −r2 ω2, no sliding): M = kr θ up to the cap η (r1 + r2)/2 Fn."""
    n, w2 = 1000, 20.0
    w1 = -w2 * R2 / R1
    lam = lammps_two_spheres(n, w1=(0, 0, w1), w2=(0, 0, w2))
    y = yade_two_spheres(tmp_path, "roll", n, ang_vel1=[0, 0, w1], ang_vel2=[0, 0, w2])
    ml = np.array([r[2] for r in lam])
    my = -y[["mroll_x", "mroll_y", "mroll_z"]].to_numpy()  # YADE: -moment_bending acts on sphere 1
    law = mapping.target_law(MAT["Ec"], MAT["nu_c"], MAT["mu"], MAT["beta"], MAT["eta"], R1, R2)
    cap = law["max_roll_pl"] * law["kn"] * (R1 + R2 - D0)
    elastic = np.linalg.norm(my, axis=1) < 0.999 * cap
    assert 100 < elastic.sum() < n - 100  # both regimes are tested
    assert rel_err(ml, my) < REL
    assert np.abs(np.linalg.norm(ml[~elastic], axis=1) / cap - 1).max() < REL
    assert max(r[1] for r in lam) < 1e-9 * cap / R1  # rolling without sliding: no tangential force


@needs_yade
def test_two_spheres_tangential_force_elastic(tmp_path):
    """Slow sliding (10 nm in 1000 steps, far below the Coulomb limit): Ft = ks u_t.  YADE's
    default avoidGranularRatcheting scales the translational increment by (r1 + r2)/(r1 + r2 − δ);
    LAMMPS does not, so this compares with it off (contact-point velocities, as LAMMPS)."""
    n, v = 1000, 1e-5
    lam = lammps_two_spheres(n, vel2=(0, v, 0))
    y = yade_two_spheres(tmp_path, "shear", n, agr=False, vel2=[0, v, 0])
    fl = np.array([r[1] for r in lam])
    assert rel_err(fl, y.fs.to_numpy()) < REL
    ks = mapping.target_law(MAT["Ec"], MAT["nu_c"], MAT["mu"], MAT["beta"], MAT["eta"], R1, R2)["ks"]
    assert fl[-1] == pytest.approx(ks * n * v * DT, rel=1e-6)
    # with YADE's default the difference is the factor alpha = (r1 + r2)/(r1 + r2 - δ), ~6e-4 here
    ya = yade_two_spheres(tmp_path, "shear_agr", n, agr=True, vel2=[0, v, 0])
    alpha = (R1 + R2) / (R1 + R2 - (R1 + R2 - D0))
    assert ya.fs.iloc[-1] / fl[-1] == pytest.approx(alpha, rel=1e-5)


@needs_yade
def test_two_spheres_coulomb_cap(tmp_path):
    """Fast sliding: |Ft| = μ Fn once ks u_t exceeds it (Fn from the positions of the same step)."""
    n, v = 1000, 5e-3
    lam = lammps_two_spheres(n, vel2=(0, v, 0))
    y = yade_two_spheres(tmp_path, "slide", n + 1, agr=False, vel2=[0, v, 0])
    fl, fnl = np.array([r[1] for r in lam]), np.array([r[0] for r in lam])
    sliding = fl > 0.999 * MAT["mu"] * fnl
    assert sliding.sum() > 500
    assert rel_err(fl[sliding], y.fs.to_numpy()[1:][sliding]) < REL
    assert rel_err(fl[sliding], MAT["mu"] * fnl[sliding]) < 1e-9


# ----------------------------------------------------------------------------- a periodic cluster

def fcc_cluster(seed=3, a=2.0 * 1.40e-3, cells=3):
    """108 spheres on an FCC lattice in a periodic cube (3 cells: YADE needs spheres below half the cell): 12 oblique contacts each, some across the
    cell boundary; radii slightly above half the neighbour distance (overlaps ~0.2 %)."""
    rng = np.random.default_rng(seed)
    base = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    pts = np.array([(np.array([i, j, k]) + b) * a for i in range(cells) for j in range(cells) for k in range(cells)
                    for b in base]) + 0.25 * a
    r0 = a / math.sqrt(2) / 2
    radii = np.where(rng.random(len(pts)) < 0.5, 1.0015, 1.0030) * r0  # two classes: two atom types
    return pts, radii, cells * a


def lammps_cluster(remap: str, steps: int, g: float):
    """The cluster's cell compressed in z at a constant engineering rate g (dH/dt = g H0), massive
    spheres; numerics.remap 'affine' (templates/kinematics.j2) or 'x'."""
    pts, radii, Lc = fcc_cluster()
    classes = sorted(set(radii.tolist()))
    cmds = ["units si", "atom_style sphere", "atom_modify map array sort 0 0.0", "boundary p p p", "comm_modify vel yes",
            "newton on", f"region b block 0 {Lc!r} 0 {Lc!r} 0 {Lc!r}", f"create_box {len(classes)} b"]
    for k, (p, r) in enumerate(zip(pts.tolist(), radii.tolist()), start=1):
        t = classes.index(r) + 1
        cmds += [f"create_atoms {t} single {p[0]!r} {p[1]!r} {p[2]!r}", f"set atom {k} diameter {2 * r!r}"]
    cmds += ["set group all density 1e20", "pair_style granular"]
    L = lammps(cmds)
    L.commands_string(pair_coeffs(classes))
    L.commands_list([f"timestep {DT!r}", "neighbor 2e-4 nsq", "neigh_modify delay 0 every 1 check yes",
                     "fix integrate all nve/sphere", "fix damp all damping/cundall 0.2 0.2",
                     "compute pv all pressure NULL virial", *COMPUTES, "thermo_style custom step", "thermo 100000",
                     "variable cl_s0 equal $(step)", "variable cl_H0 equal $(lz)",
                     f"variable cl_dz equal ({g!r})*v_cl_H0*dt*(step-v_cl_s0)",
                     f"variable cl_vz equal ({g!r})*v_cl_H0"])
    if remap == "affine":
        ctx = {"damping": 0.2, "dt": DT, "affine_forces": "variables"}
        kin = environment().get_template("kinematics.j2").make_module({"ctx": ctx})
        L.commands_string(str(kin.open([{"mode": "fixed"}, {"mode": "fixed"}, {"mode": "var", "d": "cl_dz", "v": "cl_vz"}])))
    else:
        L.command("fix load all deform 1 z variable v_cl_dz v_cl_vz remap x units box")
    L.command(f"run {steps} post no")
    out = contacts(L, len(pts))
    L.close()
    return out


def yade_cluster(tmp_path, steps, g):
    pts, radii, Lc = fcc_cluster()
    job = {"cell": [Lc, Lc, Lc], "spheres": [[*p, r] for p, r in zip(pts.tolist(), radii.tolist())],
           "material": {**MAT, "rho": 1e20}, "damping": 0.2, "dt": DT, "avoid_granular_ratcheting": False,
           "stage": {"kind": "kinematic", "vel_grad": [[0, 0, 0], [0, 0, 0], [0, 0, g]], "steps": steps,
                     "linear": True}}
    d = pd.read_csv(run_yade(job, tmp_path, "cluster"))
    return {(int(r.i), int(r.j)): (np.array([r.fnx, r.fny, r.fnz]), np.array([r.ftx, r.fty, r.ftz]))
            for r in d.itertuples()}


@needs_yade
def test_periodic_cluster_affine_kinematics(tmp_path):
    """Affine compression of a periodic cluster (0.05 % in 1000 steps): YADE's cell gives the
    spheres its velocity field, so the oblique contacts build tangential forces; LAMMPS with
    numerics.remap = 'affine' gives the same contact forces to 1e-6, remap x has none."""
    steps, g = 1000, -0.5
    y = yade_cluster(tmp_path, steps, g)
    a = lammps_cluster("affine", steps, g)
    x = lammps_cluster("x", steps, g)
    assert set(a) == set(y) and len(y) > 500  # the same contacts, across the boundary too
    fn_y = np.array([y[k][0] for k in sorted(y)])
    ft_y = np.array([y[k][1] for k in sorted(y)])
    fn_a = np.array([a[k][0] for k in sorted(y)])
    ft_a = np.array([a[k][1] for k in sorted(y)])
    ft_x = np.array([x[k][1] for k in sorted(y)])
    assert np.abs(ft_y).max() > 0.01 * np.abs(fn_y).max()  # tangential forces matter here
    assert rel_err(fn_a, fn_y) < REL
    assert rel_err(ft_a, ft_y) < REL
    assert rel_err(ft_x, ft_y) > 0.5  # remap x: the springs miss the affine relative motion


# ----------------------------------------------------------------------------- a sheared packing

def test_export_signs_two_spheres(tmp_path):
    """export_state's conventions: the exported tangential force and rolling moment of the pair
    are what LAMMPS applies to its first sphere (atom forces and torques of the step)."""
    L = lammps(["units si", "atom_style sphere", "atom_modify map array", "boundary p p p", "comm_modify vel yes",
                "newton on", "region b block -0.01 0.01 -0.01 0.01 -0.01 0.01", "create_box 2 b",
                "create_atoms 1 single 0 0 0", f"create_atoms 2 single 0 0 {D0!r}",
                f"set type 1 diameter {2 * R1!r}", f"set type 2 diameter {2 * R2!r}", "set group all density 2650",
                "pair_style granular"])
    L.commands_string(pair_coeffs([R1, R2]))
    L.commands_list([f"timestep {DT!r}", "compute pv all pressure NULL virial", "variable sxx equal c_pv[1]",
                     "variable syy equal c_pv[2]", "variable szz equal c_pv[3]",
                     "set atom 2 vx 1e-3", "set atom 2 omega 0 5 0", "thermo_style custom step", "run 50 post no"])
    st = harness.export_state(L)
    f = L.numpy.extract_atom("f")[:2]
    t = L.numpy.extract_atom("torque")[:2]
    (i, j), = st.pairs
    assert (i, j) == (0, 1)
    fn = np.array([0.0, 0.0, -f[0][2]])  # normal along z: the z force on sphere 1 is the normal part
    assert st.ft[0] == pytest.approx(np.array(f[0]) + fn, abs=1e-12)
    # torque on sphere 1 = tangential-force torque (arm r1 − δ/2 towards sphere 2) + rolling moment
    arm = np.array([0, 0, R1 - 0.5 * (R1 + R2 - D0)])
    assert st.mr[0] == pytest.approx(np.array(t[0]) - np.cross(arm, st.ft[0]), rel=1e-9, abs=1e-15)
    assert np.linalg.norm(st.mr[0]) > 0 and np.linalg.norm(st.ft[0]) > 0


def _packing_spec(boundary: str):
    from lammps_triax.model.specs import Drained, Equilibrate, Output, RunSpec, Sample, Undrained
    return RunSpec(name=f"yc_{boundary}", sample=Sample(n=250, mu_prep=0.3, seed=1, boundary=boundary),
                   stages=(fast_compress(), Equilibrate(), Drained(rate=0.5, eps_a_end=0.01),
                           Undrained(rate=0.5, eps_a_end=0.01)), output=Output(history_every=500))


@pytest.fixture(scope="module")
def packing_check(tmp_path_factory):
    """250 spheres prepared in LAMMPS; drained and undrained to 1 % at 0.5 /s from the same
    state in YADE and in LAMMPS (affine, and remap x for the contrast)."""
    out = tmp_path_factory.mktemp("yade_check")
    return harness.check_run(_packing_spec("periodic"), out, remaps=("x",), yade=YADE is not None)


@needs_yade
def test_walls_drained_and_undrained_match_yade(tmp_path):
    """The same between rigid frictionless walls (YADE: aabbWalls + TriaxialStressController)."""
    for r in harness.check_run(_packing_spec("walls"), tmp_path):
        y = compare.figures(compare.read(r.yade))
        w = compare.figures(compare.read(r.lammps["walls"], r.initial))
        for name in ("E_sec_MPa", "q@1_kPa", "p@1_kPa", "eps_v@1_pct", "Z0"):
            d, ok = compare.difference(name, w[name], y[name])
            assert ok, (r.stage, name, w[name], y[name], d)


@needs_yade
def test_packing_drained_and_undrained_match_yade(packing_check):
    for r in packing_check:
        y = compare.figures(compare.read(r.yade))
        a = compare.figures(compare.read(r.lammps["affine"], r.initial))
        x = compare.figures(compare.read(r.lammps["x"], r.initial))
        for name in ("E_sec_MPa", "q@1_kPa", "p@1_kPa", "eps_v@1_pct", "Z0"):
            d, ok = compare.difference(name, a[name], y[name])
            assert ok, (r.stage, name, a[name], y[name], d)
        assert y["Z0"] == a["Z0"]  # the same state: the same contacts
        d, ok = compare.difference("E_sec_MPa", x["E_sec_MPa"], y["E_sec_MPa"])
        assert d > 0.1, (r.stage, "remap x should miss the affine tangential stiffness", d)


def test_packing_export_is_the_lammps_state(packing_check):
    """The exported state carries the LAMMPS stress: the contacts' forces and moments balance
    the packing (what YADE reads back) and Z counts the same touching pairs."""
    r = packing_check[0]
    h = pd.read_csv(r.lammps["affine"], comment="#")
    assert r.initial["p_kPa"] == pytest.approx(200.0, rel=0.02)
    assert r.initial["Z"] == pytest.approx(h.Z.iloc[0], rel=0.05)
    if YADE is not None:
        y = pd.read_csv(r.yade)
        assert y.p_kPa.iloc[0] == pytest.approx(r.initial["p_kPa"], rel=1e-5)  # YADE's first row: the same stress
        assert y.q_kPa.iloc[0] == pytest.approx(r.initial["q_kPa"], abs=1e-3 * r.initial["p_kPa"])
        s = json.loads(Path(r.yade).with_name("history.summary.json").read_text())
        assert s["import"]["yade_contacts_not_in_file"] == 0
        assert s["import"]["matched"] == s["import"]["contacts_in_file"]


def test_callback_and_variables_give_the_same_bits(packing_check, tmp_path, monkeypatch):
    """The driver's fix external callback (numpy) and the deck's atom-style variables compute the
    affine kinematics forces with the same operations: identical histories."""
    import dataclasses
    from lammps_triax.lammps import plan as plan_mod
    from lammps_triax.model.specs import Drained
    r = packing_check[0]
    restart = Path(r.lammps["affine"]).parent.parent / "prep" / "stage2_equilibrate.restart"
    spec = _packing_spec("periodic")
    stage = Drained(rate=0.5, eps_a_end=0.002)
    a = pd.read_csv(harness.run_lammps_shear(spec, stage, restart, tmp_path / "cb", "affine", 100), comment="#")
    ctx = plan_mod.RunPlan.context
    monkeypatch.setattr(plan_mod.RunPlan, "context", lambda self, *k, **kw: {**ctx(self, *k, **kw),
                                                                             "affine_forces": "variables"})
    b = pd.read_csv(harness.run_lammps_shear(spec, stage, restart, tmp_path / "var", "affine", 100), comment="#")
    num = a.select_dtypes("number").columns
    assert len(a) > 5 and a.shape == b.shape
    assert float((a[num] - b[num]).abs().max().max()) == 0.0


def test_figures_and_tolerances():
    """compare.figures on a history with known values; the tolerance rules."""
    e = np.linspace(0, 0.12, 121)
    h = pd.DataFrame({"stage": "drained", "eps_a": e, "q_kPa": 300 * np.tanh(e / 0.01) + 0.0,
                      "eps_v": 0.5 * e - 5 * e**2, "p_kPa": 200 + 100 * np.tanh(e / 0.01), "Z": 4.0 + e})
    f = compare.figures(h)
    assert f["E_sec_MPa"] == pytest.approx(300 * np.tanh(0.1) / 0.001 / 1e3, rel=1e-3)
    assert f["q@5_kPa"] == pytest.approx(300 * np.tanh(5), rel=1e-6)
    assert f["eps_v@10_pct"] == pytest.approx(100 * (0.05 - 0.05), abs=1e-9)
    assert f["eps_peak_pct"] == pytest.approx(12.0) and f["Z0"] == 4.0
    assert compare.difference("q@1_kPa", 104.9, 100.0)[1] and not compare.difference("q@1_kPa", 106, 100)[1]
    assert compare.difference("q@2_kPa", 1.5, 0.1)[1]          # both near zero: the 2 kPa floor
    assert not compare.difference("eps_v@5_pct", 1.0, 0.6)[1]  # 0.4 % apart, 0.3 % allowed
    assert compare.difference("Z0", 4.05, 4.0)[1] and not compare.difference("E_sec_MPa", 10.3, 10.0)[1]
