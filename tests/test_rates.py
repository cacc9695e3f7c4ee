"""Shear rate from a target inertial number: I = ε̇ d50 √(ρ/p′0) (lammps_triax.model.rates)."""
import dataclasses
import math

import pytest

from lammps_triax.lammps.plan import build_plan
from lammps_triax.runs.summary import plan_record
from lammps_triax.model.program import program_from_dict
from lammps_triax.model.rates import VERIFIED_I, VERIFIED_KINDS
from lammps_triax.model.specs import Drained, Sample, Undrained
from lammps_triax.model.validation import SpecError

D50 = 0.14e-3 * 70          # the thesis d50 scaled by 70 (m)
RHO = 2650.0


def program(stage: dict, p0=200e3):
    return program_from_dict({"name": "p", "sample": {"n": 200, "p0": p0},
                              "stages": [{"kind": "compress"}, {"kind": "equilibrate"}, stage]}).runs[0]


@pytest.mark.parametrize("kind", ["drained", "undrained", "cyclic"])
def test_rate_follows_from_the_inertial_number(kind):
    spec = program({"kind": kind, "inertial_number": 4e-4})
    expected = 4e-4 / (D50 * math.sqrt(RHO / 200e3))      # 0.355 1/s at 200 kPa
    assert spec.stages[2].rate == pytest.approx(expected, rel=1e-12)
    st = build_plan(spec).stages[2]
    assert st.rate == pytest.approx(expected, rel=1e-12)
    rec = plan_record(build_plan(spec))["stages"][2]
    assert rec["rate_from"] == "inertial_number" and rec["inertial_number"] == pytest.approx(4e-4, rel=1e-12)
    assert rec["rate_verified"] is (4e-4 <= VERIFIED_I and kind in VERIFIED_KINDS)


def test_constant_inertial_number_scales_the_rate_with_root_pressure():
    lo = program({"kind": "drained", "inertial_number": 2e-4}, p0=100e3)
    hi = dataclasses.replace(lo, sample=dataclasses.replace(lo.sample, p0=400e3))  # re-resolved for the new p0
    assert hi.stages[2].rate / lo.stages[2].rate == pytest.approx(2.0, rel=1e-12)
    cell = dataclasses.replace(lo, stages=lo.stages[:2] + (Drained(inertial_number=2e-4, cell_pressure=400e3),))
    assert cell.stages[2].rate == pytest.approx(hi.stages[2].rate, rel=1e-12)   # the drained cell pressure counts


def test_a_given_rate_is_recorded_with_its_inertial_number():
    spec = program({"kind": "undrained", "rate": 0.08})
    rec = plan_record(build_plan(spec))["stages"][2]
    assert rec["rate_from"] == "rate" and rec["rate"] == 0.08
    assert rec["inertial_number"] == pytest.approx(0.08 * D50 * math.sqrt(RHO / 200e3), rel=1e-12)


def test_rate_and_inertial_number_together_are_refused():
    with pytest.raises(SpecError, match="give 'rate' or 'inertial_number', not both"):
        program({"kind": "drained", "rate": 0.08, "inertial_number": 1e-4})


@pytest.mark.parametrize("bad", [-1e-4, 0.0, 0.5])
def test_inertial_number_out_of_range_is_refused(bad):
    with pytest.raises(SpecError, match="inertial_number"):
        program({"kind": "drained", "inertial_number": bad})


def test_python_built_stage_resolves_too():
    from lammps_triax.model.specs import Compress, Equilibrate, RunSpec
    spec = RunSpec(sample=Sample(n=200), stages=(Compress(), Equilibrate(), Undrained(inertial_number=1e-4)))
    assert spec.stages[2].rate == pytest.approx(1e-4 / (D50 * math.sqrt(RHO / 200e3)), rel=1e-12)


def test_with_inertial_number_sets_every_shear_stage():
    """`lammps-triax run --inertial-number I`: every shear stage of a program at the same I."""
    from lammps_triax.model.program import load_program
    from pathlib import Path
    prog = load_program(Path(__file__).resolve().parents[1] / "programs" / "thesis" / "cyclic.toml")
    spec = prog.runs[0].with_inertial_number(5e-4)
    (st,) = [s for s in spec.stages if s.kind == "cyclic"]
    assert prog.runs[0].stages[2].rate == 0.001 and st.inertial_number == 5e-4
    assert st.rate == pytest.approx(5e-4 / (D50 * math.sqrt(RHO / spec.sample.p0)), rel=1e-12)
    assert [s.kind for s in spec.stages] == [s.kind for s in prog.runs[0].stages]


def test_spec_with_inertial_number_survives_a_dict_round_trip():
    """run.json / spec.json hold spec.to_dict() (the derived rate and I): reading it back must give
    the same spec (resume, collect and the bench read specs this way)."""
    from lammps_triax.model.specs import run_spec_from_dict
    spec = program({"kind": "drained", "inertial_number": 3e-4}, p0=150e3)
    back = run_spec_from_dict(spec.to_dict())
    assert back == spec and back.stages[2].rate == spec.stages[2].rate
    plain = program({"kind": "undrained", "rate": 0.2})
    assert run_spec_from_dict(plain.to_dict()) == plain


@pytest.mark.parametrize("kind, rate", [("drained", 0.08), ("undrained", 0.08), ("cyclic", 0.001),
                                        ("drained", 2.0), ("cyclic", 2.0)])
def test_fast_runs_checked_kinds_at_the_checked_number_and_never_slows_a_stage(kind, rate):
    """``run --fast``: a stage of a checked kind below VERIFIED_I goes to VERIFIED_I; a faster stage,
    or a kind not checked, keeps its rate."""
    spec = program({"kind": kind, "rate": rate})
    fast = spec.with_verified_rates()
    own_I = rate * D50 * math.sqrt(RHO / 200e3)
    expected = VERIFIED_I / (D50 * math.sqrt(RHO / 200e3)) if kind in VERIFIED_KINDS and own_I < VERIFIED_I else rate
    assert fast.stages[2].rate == pytest.approx(expected, rel=1e-12)
    assert fast.stages[:2] == spec.stages[:2]
    rec = plan_record(build_plan(fast))["stages"][2]
    assert rec["rate_from"] == ("inertial_number" if expected != rate else "rate")
    if expected != rate:   # at the checked I (= the quasi-static bound): no "not quasi-static" warning
        assert rec["inertial_number"] == pytest.approx(VERIFIED_I, rel=1e-12) and rec["rate_verified"]
        assert not [w for w in build_plan(fast).warnings if "quasi-static" in w]
