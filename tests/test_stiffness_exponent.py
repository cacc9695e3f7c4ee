"""The rough-contact extension: the contact modulus follows the specimen's p′0,
Ec(p′0) = Ec (p′0/p_ref)^m (lammps_triax/model/contact.py), the candidate ``stiffness_exponent``.

Checked against numbers the code does not compute: the stiffnesses and time step of the stage
plan scale as (p′0/p_ref)^m and (p′0/p_ref)^(-m/2); m = 0 leaves every spec, key and run as it
was; and, in LAMMPS, with m = 1 the stiffness number Ec/p′0 is the same at every pressure, so by
dimensional analysis (the same I, friction, damping and packing) E01/p′0 does not depend on p′0:
n = 1, where the linear contact gives about 0.2 (analysis/results/stiffness_exponent).

The packing slope s (``packing_stiffness_exponent``): each test's run takes m + s (1 − I_D) at its
own relative density, which the plan's stiffness ratios show against that closed form; I_D = 1 is
the plain rough contact; a run that has a slope and no relative density is refused in one line.
"""
from __future__ import annotations

import dataclasses
import math

import pandas as pd
import pytest

from lammps_triax.discrepancy import mechanisms as M
from lammps_triax.discrepancy.design import PlannedTest, spec_for_test
from lammps_triax.discrepancy.features import curve_from_history, secant_modulus_MPa, stiffness_exponent
from lammps_triax.lammps.plan import build_plan
from lammps_triax.model.contact import at_density, at_pressure, contact_modulus
from lammps_triax.model.specs import Compress, Drained, Equilibrate, Material, Output, RunSpec, Sample
from lammps_triax.model.validation import SpecError
from lammps_triax.runs.runner import run_spec
from lammps_triax.workflows.batch import density_stand_in
from lammps_triax.workflows.preparation import compression_spec
from lammps_triax.workflows.sweep import spec_key

P_REF = 200e3


def spec(p0: float, m: float = 0.0, seed: int = 1, n: int = 300) -> RunSpec:
    mat = dataclasses.replace(Material(), stiffness_exponent=m, stiffness_p_ref=P_REF)
    return RunSpec(name=f"s{seed}_p{p0 / 1e3:g}_m{m:g}", material=mat, sample=Sample(n=n, seed=seed, p0=p0, mu_prep=0.1),
                   stages=(Compress(gain=8.0, max_rate=8.0), Equilibrate(),
                           Drained(inertial_number=2.5e-4, eps_a_end=0.003)),
                   output=Output(history_every=10))


def test_m_zero_changes_nothing():
    base = Material()
    assert at_pressure(base, 50e3) is base and contact_modulus(base, 50e3) == base.Ec
    s = spec(50e3)
    d = s.to_dict()["material"]
    assert "stiffness_exponent" not in d and "stiffness_p_ref" not in d      # the keys of earlier runs stay
    plain = dataclasses.replace(s, material=dataclasses.replace(Material()))
    assert spec_key(s) == spec_key(plain)


def test_stiffnesses_and_time_step_follow_p0():
    m = 0.5
    lo, hi = build_plan(spec(50e3, m)), build_plan(spec(400e3, m))
    ref = build_plan(spec(P_REF, m))
    base = build_plan(spec(P_REF))
    assert [p.kn for p in ref.pairs] == [p.kn for p in base.pairs] and ref.dt == base.dt
    for a, b in zip(lo.pairs, hi.pairs):
        assert math.isclose(b.kn / a.kn, 8.0 ** m, rel_tol=1e-12)
        assert math.isclose(b.kt / a.kt, 8.0 ** m, rel_tol=1e-12)
    assert math.isclose(lo.dt / hi.dt, 8.0 ** (m / 2), rel_tol=1e-12)


def test_the_candidate_switches_it_on_at_the_studys_pressure():
    mech = M.get("stiffness_exponent")
    ctx = M.Context(p_ref=150e3)
    s, du = mech.probe(spec(50e3), ctx)
    assert s.material.stiffness_exponent == pytest.approx(0.5) and s.material.stiffness_p_ref == 150e3 and du == 0.5
    assert mech.is_on(s) and not mech.is_on(spec(50e3))


@pytest.fixture(scope="module")
def moduli(tmp_path_factory):
    root = tmp_path_factory.mktemp("rough")
    rows = []
    for m in (0.0, 1.0):
        for seed in (1,):
            for p0 in (50e3, P_REF, 400e3):
                sp = spec(p0, m, seed)
                run_spec(sp, root / sp.name, progress=False)
                h = pd.read_csv(root / sp.name / "history.csv", comment="#")
                rows.append({"m": m, "seed": seed, "p0_kPa": p0 / 1e3, "history": h,
                             "E01_MPa": secant_modulus_MPa(curve_from_history(h, "drained"), 0.001)})
    return pd.DataFrame(rows)


def test_m_one_gives_n_one_and_the_linear_law_does_not(moduli):
    n = {m: stiffness_exponent(list(g.p0_kPa), list(g.E01_MPa)) for m, g in moduli.groupby("m")}
    assert abs(n[1.0].n - 1.0) < 0.1, n[1.0]
    assert n[0.0].n < 0.45, n[0.0]
    assert n[1.0].n - n[0.0].n > 0.5


def test_at_p_ref_it_is_the_baseline_bit_for_bit(moduli):
    at = moduli[moduli.p0_kPa == P_REF / 1e3]
    for seed, g in at.groupby("seed"):
        h0, h1 = (g[g.m == m].iloc[0]["history"] for m in (0.0, 1.0))
        pd.testing.assert_frame_equal(h0, h1, check_exact=True)


# --- the exponent that follows the packing (contact recruitment): m(I_D) = m + s (1 − I_D) --------------------

def planned(rd: float) -> PlannedTest:
    return PlannedTest("T", "drained", 50.0, 0.8, rd, 0.003, mu_prep=0.1)


def test_slope_zero_changes_nothing():
    base = Material()
    assert at_density(base, 0.3) is base
    assert "stiffness_exponent_slope" not in spec(50e3).to_dict()["material"]
    s = spec(50e3, 0.4)
    assert spec_for_test(s, planned(0.3), 1, 0.08).material == s.material     # the study's specs as they were


def test_each_test_runs_with_the_exponent_of_its_relative_density():
    m, slope = 0.4, 0.5
    sloped = dataclasses.replace(spec(P_REF), material=dataclasses.replace(spec(P_REF, m).material,
                                                                             stiffness_exponent_slope=slope))
    for rd in (0.2, 0.9):
        at = {p0: spec_for_test(sloped, dataclasses.replace(planned(rd), p0_kPa=p0), 1, 0.08) for p0 in (50.0, 400.0)}
        assert at[50.0].material.stiffness_exponent_slope == 0          # spent: the spec says what it runs with
        lo, hi = (build_plan(at[p]) for p in (50.0, 400.0))
        for a, b in zip(lo.pairs, hi.pairs):                            # kn ∝ p′0^(m + s (1 − I_D))
            assert math.isclose(b.kn / a.kn, 8.0 ** (m + slope * (1 - rd)), rel_tol=1e-12)
    # the densest packing is the plain rough contact, and the exponent is clipped to its range
    dense = spec_for_test(sloped, planned(1.0), 1, 0.08)
    assert spec_key(dense) == spec_key(spec_for_test(spec(P_REF, m), planned(1.0), 1, 0.08))
    steep = dataclasses.replace(sloped, material=dataclasses.replace(sloped.material, stiffness_exponent_slope=1.5))
    assert spec_for_test(steep, planned(-0.2), 1, 0.08).material.stiffness_exponent == 1.5


def test_a_slope_without_a_relative_density_is_refused_before_it_runs():
    s = dataclasses.replace(spec(50e3), material=dataclasses.replace(Material(), stiffness_exponent_slope=0.5))
    with pytest.raises(SpecError, match="target_rd") as e:
        s.check()
    assert "\n" not in str(e.value)
    with pytest.raises(SpecError, match="target_rd"):
        build_plan(s)
    # a program's target_rd: the exponent is taken there once, and the specs derived from the run
    # for its density calibration (which drop target_rd) keep it
    ok = dataclasses.replace(s, sample=dataclasses.replace(s.sample, target_rd=0.4, mu_prep=None))
    ok.check()
    assert math.isclose(ok.contact_material().Ec, Material().Ec * (50e3 / P_REF) ** (0.5 * 0.6), rel_tol=1e-12)
    for derived in (compression_spec(ok, 0.1, [50e3]), density_stand_in(ok)):
        assert derived.sample.target_rd is None and derived.contact_material().Ec == ok.contact_material().Ec


def test_the_packing_candidate_switches_it_on_at_the_studys_pressure():
    mech = M.get("packing_stiffness_exponent")
    s, du = mech.probe(spec(50e3), M.Context(p_ref=150e3))
    assert s.material.stiffness_exponent_slope == pytest.approx(0.5) and s.material.stiffness_p_ref == 150e3
    assert du == 0.5 and s.material.stiffness_exponent == 0.0
    assert mech.is_on(s) and not mech.is_on(spec(50e3)) and mech.pressure_only
