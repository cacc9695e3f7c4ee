"""The mechanism library and the contact-law extensions it switches on.

The extensions are checked with two spheres in LAMMPS, driven by the very ``pair_coeff``
lines our templates render, against closed-form contact mechanics: the Hertz force
4/3 E* √R δ^{3/2} and its matching to the linear stiffness at the reference pressure, the
Mindlin tangential stiffness, the DMT pull-off force 4πγR and the restitution coefficient
of a damped linear contact, e = exp(−πζ/√(1 − ζ²)).
"""
from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from lammps_triax.model import contact
from lammps_triax.discrepancy import mechanisms as M
from lammps_triax.lammps.plan import build_plan
from lammps_triax.lammps.render import environment
from lammps_triax.model.specs import Material, RunSpec, Sample
from lammps_triax.model.validation import SpecError

D50 = 0.14e-3 * 70          # DEM d50 of the thesis grading (m)
RHO = 2650.0


# ----------------------------------------------------------------------------- library
def test_library_has_six_mechanisms_with_new_physics():
    runnable = [m for m in M.MECHANISMS.values() if m.runnable]
    assert len(runnable) >= 6
    assert sum(m.new_physics for m in runnable) >= 2
    base = RunSpec()
    for m in M.MECHANISMS.values():
        assert m.meaning and m.parameters
        for p in m.parameters:
            assert p.lo < p.hi and p.step > 0 and p.halfwidth > 0
            if m.runnable and p.off is None and m.switch is None:   # tuned: the baseline value is inside the range
                assert p.lo <= getattr(base.material, p.field) <= p.hi
    assert {"rolling_resistance", "interparticle_friction", "contact_stiffness", "hertz_mindlin",
            "viscous_damping", "cohesion", "particle_shape"} <= set(M.MECHANISMS)


def test_apply_maps_parameters_onto_the_material():
    base = RunSpec()
    ctx = M.Context(p_ref=150e3)
    s = M.get("interparticle_friction").apply(base, {"mu": 0.5})
    assert s.material.friction == 0.5 and base.material.friction == 0.34
    s = M.get("rolling_resistance").apply(base, {"eta": 0.6, "beta": 0.2})
    assert (s.material.eta, s.material.beta) == (0.6, 0.2)
    s = M.get("hertz_mindlin").apply(base, {"p_ref": 300e3}, ctx)
    assert s.material.normal_model == "hertz" and s.material.hertz_p_ref == 300e3
    s = M.get("cohesion").apply(base, {"gamma": 30.0}, ctx)      # DMT needs the Hertz contact
    assert s.material.normal_model == "hertz" and s.material.hertz_p_ref == 150e3 and s.material.surface_energy == 30
    s = M.get("viscous_damping").apply(base, {"zeta": 0.4})
    assert s.material.contact_damping == 0.4 and s.material.normal_model == "hooke"
    with pytest.raises(ValueError, match="outside its range"):
        M.get("interparticle_friction").apply(base, {"mu": 3.0})
    with pytest.raises(NotImplementedError):
        M.get("particle_shape").apply(base, {"clump_aspect": 1.2})


def test_probe_steps_and_calibration_start():
    base = RunSpec()
    ctx = M.Context(p_ref=173e3)
    s, du = M.get("contact_stiffness").probe(base, ctx)
    assert s.material.Ec == pytest.approx(400e6) and du == pytest.approx(math.log(2))
    s, du = M.get("hertz_mindlin").probe(base, ctx)                # one switch-on at the reference pressure
    assert du == 1.0 and s.material.normal_model == "hertz" and s.material.hertz_p_ref == 173e3
    s, du = M.get("viscous_damping").probe(base, ctx)
    assert du == pytest.approx(0.3) and s.material.contact_damping == pytest.approx(0.3)
    start = M.get("interparticle_friction").start(base, 0.2, ctx)
    assert start == {"mu": pytest.approx(0.54)}
    assert M.get("contact_stiffness").start(base, math.log(3), ctx)["Ec"] == pytest.approx(600e6)


def test_cohesion_needs_hertz_and_baseline_pairs_are_untouched():
    with pytest.raises(SpecError, match="needs normal_model"):
        Material(surface_energy=10.0).validate()
    pairs = contact.all_pairs([0.004, 0.005], 200e6, 0.3, 0.34, 0.05, 0.25)
    assert contact.extend_pairs(pairs, [0.004, 0.005], Material(), D50) is pairs
    text = _pair_lines(pairs, 0.34)
    assert "hooke" in text and "damping velocity" in text and "mindlin" not in text and "dmt" not in text


def test_apply_all_switches_in_any_order_without_clobbering():
    """Cohesion's switch also switches Hertz on (at the context's p_ref): applied after
    hertz_mindlin it must keep hertz_mindlin's p_ref, and either order gives the same material."""
    ctx = M.Context(p_ref=150e3)
    coh, hz, mu = ("cohesion", {"gamma": 0.5}), ("hertz_mindlin", {"p_ref": 40e3}), ("interparticle_friction", {"mu": 0.45})
    a = M.apply_all(RunSpec(), [hz, coh, mu], ctx).material
    b = M.apply_all(RunSpec(), [coh, mu, hz], ctx).material
    assert a == b
    assert (a.normal_model, a.hertz_p_ref, a.surface_energy, a.friction) == ("hertz", 40e3, 0.5, 0.45)
    c = M.apply_all(RunSpec(), [coh], ctx).material          # cohesion alone: Hertz at the context's p_ref
    assert (c.normal_model, c.hertz_p_ref) == ("hertz", 150e3)
    assert M.apply_all(RunSpec(), [], ctx) == RunSpec()
    e = M.apply_all(RunSpec(), [("contact_stiffness", {"Ec": 4e8}), mu], ctx).material
    assert (e.Ec, e.friction, e.normal_model) == (4e8, 0.45, RunSpec().material.normal_model)


def test_hertz_time_step_is_shorter():
    base = RunSpec(sample=Sample(n=150, mu_prep=0.2))
    hz = M.get("hertz_mindlin").apply(base, {"p_ref": 200e3})
    f = contact.stiffness_factor(hz.material, 200e3)
    assert f == pytest.approx(4.0 ** (1 / 3))
    assert build_plan(hz).dt == pytest.approx(build_plan(base).dt / math.sqrt(f))


def test_mechanisms_cli_lists_the_library():
    out = subprocess.run([sys.executable, "-m", "lammps_triax", "mechanisms"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    for name in M.MECHANISMS:
        assert name in out.stdout


# ----------------------------------------------------------------------------- two spheres in LAMMPS
def _pair_lines(pairs, friction) -> str:
    mod = environment().get_template("macros.j2").make_module({"ctx": {}})
    return str(mod.pair_coeffs(pairs, friction))


def _two_spheres(material: Material, r: float, gap: float, friction: float = 0.34):
    """LAMMPS with two equal spheres (type 1, radius r) at centre distance 2r − gap, our pair lines."""
    from lammps_triax.lammps.mpi import lammps_module
    pairs = contact.extend_pairs(
        contact.all_pairs([r], material.Ec, material.nu_c, friction, material.beta, material.eta), [r], material, D50)
    lm = lammps_module()
    L = lm.lammps(cmdargs=["-screen", "none", "-log", "none", "-nocite"])
    L.commands_string(f"""
units si
atom_style sphere
atom_modify map array
boundary f f f
newton on
comm_modify vel yes
region b block {-10 * r} {10 * r} {-10 * r} {10 * r} {-10 * r} {10 * r}
create_box 1 b
create_atoms 1 single 0 0 0
create_atoms 1 single {2 * r - gap!r} 0 0
set atom * diameter {2 * r!r} density {RHO}
pair_style granular
{_pair_lines(pairs, friction)}
compute pl all pair/local dist fx fy fz p1 p2 p3 cutoff radius
timestep 1e-8
""")
    return L, lm, pairs[0]


def _pair_force(L, lm) -> np.ndarray:
    L.command("run 0")
    a = np.array(L.numpy.extract_compute("pl", lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_ARRAY), copy=True).reshape(-1, 7)
    return a[0]


def _e_star(pp) -> float:
    return pp.E / (2.0 * (1.0 - pp.poisson ** 2))


def test_hertz_force_and_stiffness_matching():
    r = D50 / 2.0
    R = r / 2.0
    mat = Material(normal_model="hertz", hertz_p_ref=200e3)
    # the overlap at which a Hertz contact carries the mean force of a packing at p_ref
    f_ref = math.pi * D50 ** 2 * 200e3 / (5.0 * 0.6)
    probe_L, lm, pp = _two_spheres(mat, r, 1e-6)
    e_star = _e_star(pp)
    probe_L.close()
    delta_ref = (0.75 * f_ref / (e_star * math.sqrt(R))) ** (2 / 3)
    forces = {}
    for delta in (0.5 * delta_ref, delta_ref * 0.999, delta_ref * 1.001, 2.0 * delta_ref):
        L, lm, pp = _two_spheres(mat, r, delta)
        row = _pair_force(L, lm)
        L.close()
        forces[delta] = abs(row[1])
        assert forces[delta] == pytest.approx(4 / 3 * e_star * math.sqrt(R) * delta ** 1.5, rel=1e-6)
    assert forces[delta_ref * 0.999] == pytest.approx(f_ref, rel=2e-3)
    k_tangent = (forces[delta_ref * 1.001] - forces[delta_ref * 0.999]) / (0.002 * delta_ref)
    assert k_tangent == pytest.approx(2.0 * mat.Ec * R, rel=1e-3)       # = the linear kn at p_ref
    assert forces[2 * delta_ref] / forces[0.5 * delta_ref] == pytest.approx(4.0 ** 1.5, rel=1e-6)


def test_mindlin_tangential_stiffness_keeps_the_linear_ratio():
    r = D50 / 2.0
    R = r / 2.0
    mat = Material(normal_model="hertz", hertz_p_ref=200e3)
    delta, v, steps, dt = 2e-5, 1e-3, 100, 1e-8
    L, lm, pp = _two_spheres(mat, r, delta, friction=1.0)
    # both spheres frozen (no force or torque acts), the second slides sideways at constant speed
    L.commands_string(f"""
fix move all nve/sphere
fix hold all freeze
velocity all set 0 0 0
group two id 2
velocity two set 0 {v} 0
timestep {dt}
run {steps}
""")
    row = _pair_force(L, lm)
    L.close()
    u = v * steps * dt
    a = math.sqrt(R * delta)
    ft = float(np.linalg.norm(row[4:7]))
    assert ft == pytest.approx(2.0 * mat.nu_c * _e_star(pp) * a * u, rel=0.02)


def test_dmt_pulloff_force():
    r = D50 / 2.0
    R = r / 2.0
    gamma = 40.0
    delta = 1e-5
    L, lm, pp = _two_spheres(Material(normal_model="hertz", surface_energy=gamma), r, delta)
    row = _pair_force(L, lm)
    L.close()
    hertz = 4 / 3 * _e_star(pp) * math.sqrt(R) * delta ** 1.5
    assert -row[1] == pytest.approx(hertz - 4.0 * math.pi * gamma * R, rel=1e-6)


@pytest.mark.parametrize("zeta", [0.1, 0.4])
def test_viscous_damping_restitution(zeta):
    r = D50 / 2.0
    v0 = 0.01
    mat = Material(contact_damping=zeta)
    L, lm, pp = _two_spheres(mat, r, -1e-6, friction=0.0)          # 1 µm apart
    m = RHO * 4 / 3 * math.pi * r ** 3
    t_contact = math.pi / math.sqrt(pp.kn / (m / 2))
    dt = t_contact / 2000
    L.commands_string(f"""
fix move all nve/sphere
group one id 1
group two id 2
velocity one set {v0 / 2} 0 0
velocity two set {-v0 / 2} 0 0
timestep {dt!r}
run {int(3 * t_contact / dt) + int(2e-6 / v0 / dt)}
""")
    v = np.array(L.numpy.extract_atom("v")[:2], copy=True)
    L.close()
    e = (v[1, 0] - v[0, 0]) / v0
    assert e == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2)), rel=0.01)


def test_plausible_ranges_lie_inside_the_allowed_ones_and_name_a_source():
    """Each plausible range (issue: 'each mechanism documents its plausible range with its source')
    sits inside the parameter's allowed range, includes the baseline where the baseline has one,
    and says where it comes from."""
    from lammps_triax.discrepancy.mechanisms import MECHANISMS
    from lammps_triax.model.specs import Material
    seen = 0
    for m in MECHANISMS.values():
        for p in m.parameters:
            if p.plausible is None:
                continue
            seen += 1
            lo, hi = p.plausible
            assert p.lo <= lo < hi <= p.hi, (m.name, p.name)
            assert p.source, (m.name, p.name)
            if m.runnable and m.switch is None:
                assert p.is_plausible(getattr(Material(), p.field)), (m.name, p.name)
            assert not p.is_plausible(p.hi) or hi == p.hi
    assert seen >= 6


def test_rolling_resistance_steps_beta_and_fits_beta_and_eta():
    """β is the rolling candidate's primary axis (η alone has no signature at the baseline's
    β = 0.05, where the rolling spring rarely reaches its cap), and the calibration fits both."""
    base = RunSpec()
    mech = M.get("rolling_resistance")
    assert mech.primary.name == "beta" and {p.name for p in mech.fitted} == {"beta", "eta"}
    spec, du = mech.probe(base)
    assert spec.material.beta > base.material.beta and spec.material.eta == base.material.eta
    assert du == pytest.approx(math.log(spec.material.beta / base.material.beta))


def test_cohesion_is_ranked_over_the_hertz_contact():
    """Cohesion's DMT switch turns the Hertz contact on too: its signature is taken against the
    hertz_mindlin probe, which must be the same Hertz contact (same p_ref) without adhesion."""
    base = RunSpec()
    ctx = M.Context(p_ref=141e3)
    coh, _ = M.get("cohesion").probe(base, ctx)
    hz, _ = M.get("hertz_mindlin").probe(base, ctx)
    assert M.get("cohesion").signature_over == "hertz_mindlin"
    assert dataclasses.replace(coh.material, surface_energy=0.0) == hz.material
