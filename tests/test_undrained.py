"""Undrained (constant-volume) triaxial compression on small periodic samples.

Independent references: conservation of the cell volume (V/V0 = 1, and the void ratio that
LAMMPS computes from the cell volume), the imposed kinematics (eps_a = rate·t), the definition
of the pore pressure at constant cell pressure (Δu = p′0 + q/3 − p′), the equal lateral
stresses of 'equal_stress', and soil mechanics: a loose sample contracts (p′ falls, Δu > 0),
a dense one dilates (p′ rises, Δu < 0).
"""
import numpy as np
import pytest

from conftest import fast_compress, small_spec
from lammps_triax.lammps.plan import build_plan
from lammps_triax.runs.runner import run_spec
from lammps_triax.postprocess.history import read_history
from lammps_triax.model.invariants import excess_pore_pressure
from lammps_triax.model.specs import Equilibrate, Numerics, Undrained
from lammps_triax.model.validation import SpecError

RATE = 0.5
#: name: (mu_prep, lateral, remap, eps_a_end)
CASES = {
    "loose": (0.3, "equal_strain", "x", 0.03),
    "loose_eqstress": (0.3, "equal_stress", "x", 0.03),
    "dense": (0.0, "equal_strain", "x", 0.02),
    "dense_remap_v": (0.0, "equal_strain", "v", 0.02),
    "loose_affine": (0.3, "equal_strain", "affine", 0.03),     # the default kinematics
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("undrained")
    out = {}
    for name, (mu, lateral, remap, eps) in CASES.items():
        spec = small_spec(name, n=250, mu_prep=mu, numerics=Numerics(remap=remap),
                          stages=(fast_compress(), Equilibrate(), Undrained(rate=RATE, eps_a_end=eps, lateral=lateral)))
        run_spec(spec, base / name, progress=False)
        h = read_history(base / name)
        out[name] = h[h.stage == "undrained"].reset_index(drop=True)
    return out


def test_volume_constant_on_every_row(runs):
    for name, u in runs.items():
        assert len(u) > 10
        # V/V0 − 1 = −eps_v, and e = V/Vs − 1 is computed by LAMMPS from the cell volume itself
        assert np.abs(u.eps_v).max() <= 1e-9, name
        e0 = u.e.iloc[0]
        assert np.abs(u.e / e0 - 1).max() <= 1e-9, name


def test_axial_strain_follows_the_rate(runs):
    """eps_a = rate·t. The rows of fix print show the cell as the step found it (fix deform moves it
    later in the step), one step behind their time; the stage's last row is written after the run."""
    for name, u in runs.items():
        np.testing.assert_allclose(np.diff(u.eps_a)[1:-1], RATE * np.diff(u.time_s)[1:-1], rtol=1e-6, err_msg=name)
        assert u.eps_a.iloc[-1] == pytest.approx(RATE * (u.time_s.iloc[-1] - u.time_s.iloc[0]), rel=1e-8)
        assert u.eps_a.iloc[-1] == pytest.approx(CASES[name][3], rel=1e-3)


def test_pore_pressure_at_constant_cell_pressure(runs):
    for name, u in runs.items():
        p0 = u.p_kPa.iloc[0]
        np.testing.assert_allclose(u.du_kPa, excess_pore_pressure(p0, u.p_kPa, u.q_kPa), rtol=1e-7, atol=1e-6)
        np.testing.assert_allclose(u.r_u, u.du_kPa / p0, rtol=1e-7, atol=1e-9)

def test_inertial_number_is_logged(runs):
    """I = ε̇ d50 √(ρ/p′) on every row, with the stage's rate and the current p′."""
    from lammps_triax.lammps.plan import inertial_number
    from lammps_triax.model.specs import Grading, Material
    d50, rho = Grading().d50_dem, Material().density
    for name, u in runs.items():
        ok = u.p_kPa > 1
        expected = [inertial_number(RATE, d50, rho, p * 1e3) for p in u.p_kPa[ok]]
        np.testing.assert_allclose(u.I[ok], expected, rtol=1e-4, err_msg=name)


def test_loose_contracts_dense_dilates(runs):
    """Undrained: contraction shows as p′ falling (Δu > 0), dilation as p′ rising (Δu < 0)."""
    for name in ("loose", "loose_eqstress", "loose_affine"):
        u = runs[name]
        at1 = np.interp(0.01, u.eps_a, u.p_kPa)
        assert at1 < 0.9 * u.p_kPa.iloc[0], (name, at1)
        assert np.interp(0.01, u.eps_a, u.du_kPa) > 0
    for name in ("dense", "dense_remap_v"):
        u = runs[name]
        assert u.p_kPa.iloc[-1] > 1.3 * u.p_kPa.iloc[0], name
        assert u.du_kPa.iloc[-1] < 0 and u.q_kPa.iloc[-1] > 200, name


def _lateral_mismatch(u):
    """|σxx − σyy| over their mean, on quasi-static rows that still carry stress."""
    ok = (u.p_kPa > 0.2 * u.p_kPa.iloc[0]) & (u.ub < 0.01)
    return ((u.sxx_kPa - u.syy_kPa).abs() / (0.5 * (u.sxx_kPa + u.syy_kPa)))[ok]


def test_equal_stress_holds_sigma2_equal_sigma3(runs):
    """vol/balance/p: σ2 = σ3 within 2 %; equal lateral strains leave them apart (reported)."""
    mm = _lateral_mismatch(runs["loose_eqstress"])
    assert len(mm) >= 5 and mm.max() <= 0.02, mm.max()
    es = _lateral_mismatch(runs["loose"])
    print(f"equal_strain: |σxx − σyy|/mean max {es.max():.3f}, mean {es.mean():.3f}; "
          f"equal_stress: max {mm.max():.4f}")


def test_equal_stress_needs_remap_x():
    spec = small_spec("r", numerics=Numerics(remap="v"),
                      stages=(fast_compress(), Undrained(lateral="equal_stress")))
    with pytest.raises(SpecError, match="remap"):
        build_plan(spec)


def test_remap_v_gets_the_affine_velocity_field(runs, tmp_path):
    """remap v: the box rates come from variables (not 'volume', whose rate this LAMMPS stores
    as a strain rate) and the particles get the cell's affine velocity field."""
    from lammps_triax.lammps.render import render_stage_begin, render_stage_end
    for remap, n_ramps in (("x", 0), ("v", 3)):
        plan = build_plan(small_spec("r", numerics=Numerics(remap=remap),
                                     stages=(fast_compress(), Undrained(rate=RATE))))
        text = render_stage_begin(plan.stages[1], plan.context())
        (load,) = [ln for ln in text.splitlines() if ln.startswith("fix load")]
        assert " volume" not in load and f"remap {remap}" in load
        assert text.count("velocity all ramp") == n_ramps
        assert render_stage_end(plan.stages[1], plan.context()).count("velocity all ramp") == n_ramps
