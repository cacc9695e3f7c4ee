"""Programs and specs: good ones load, bad ones fail before anything runs, with a clear message."""
import textwrap
import warnings

import pytest

from lammps_triax.workflows.batch import density_stand_in
from lammps_triax.lammps.plan import build_plan
from lammps_triax.model.program import load_program, program_from_dict
from lammps_triax.model.validation import SpecError

from failure_modes import failure_mode


def test_shipped_programs_load_and_plan(root):
    for path in sorted((root / "programs").rglob("*.toml")):
        prog = load_program(path)
        assert prog.runs, path
        for spec in prog.runs:
            plan = build_plan(density_stand_in(spec))   # target_rd / target_e0: calibrated before a run
            assert plan.n == spec.sample.n
            assert 0 < plan.dt < plan.dt_scale


def test_runs_merge_over_base_and_seeds_expand():
    prog = program_from_dict({"name": "p", "sample": {"n": 200, "mu_prep": 0.2},
                              "stages": [{"kind": "compress"}, {"kind": "drained", "eps_a_end": 0.05}],
                              "runs": [{"name": "a", "sample": {"mu_prep": 0.5}, "seeds": [3, 4]},
                                       {"name": "b", "stage_overrides": {"1": {"rate": 0.2}}}]})
    names = [r.name for r in prog.runs]
    assert names == ["a_s3", "a_s4", "b"]
    assert prog.runs[0].sample.mu_prep == 0.5 and prog.runs[0].sample.n == 200 and prog.runs[1].sample.seed == 4
    assert prog.runs[2].stages[1].rate == 0.2 and prog.runs[2].sample.mu_prep == 0.2


BAD = [
    ({"materail": {}}, "unknown key 'materail' (did you mean 'material'?)"),
    ({"material": {"Ecc": 1e8}}, "unknown key 'Ecc' (did you mean 'Ec'?)"),
    ({"material": {"Ec": -1.0}}, "material.Ec = -1.0 Pa is out of range"),
    ({"material": {"Ec": "200MPa"}}, "material.Ec: expected a number"),
    ({"material": {"density": 0}}, "material.density = 0.0 kg/m3 is out of range"),
    ({"material": {"friction": -0.1}}, "material.friction = -0.1 is out of range"),
    ({"material": {"eta": 7}}, "material.eta = 7.0 is out of range"),
    ({"grading": {"Cu": 0.9}}, "grading.Cu = 0.9 is out of range"),
    ({"sample": {"n": 10}}, "sample.n = 10 is out of range"),
    ({"sample": {"p0": 0}}, "sample.p0 = 0.0 Pa is out of range"),
    ({"sample": {"n": 1000, "side": 0.05}}, "sample.n = 1000 is too large for the box"),
    ({"sample": {"n": 60, "side": 2.0}}, "sample.n = 60 is too small for the box"),
    ({"sample": {"boundary": "perodic"}}, "sample.boundary: 'perodic' is not one of"),
    ({"stages": [{"kind": "drainned"}]}, "unknown stage 'drainned' (did you mean 'drained'?)"),
    ({"stages": [{"kind": "drained"}]}, "the first stage must be 'compress'"),
    ({"stages": [{"kind": "compress"}, {"kind": "drained", "rate": -0.1}]}, "stages[1].rate = -0.1 1/s is out of range"),
    ({"stages": [{"kind": "compress"}, {"kind": "drained", "rate": 50.0}]}, "rate = 50.0 1/s is out of range"),
    ({"stages": [{"kind": "compress"}, {"kind": "drained", "rate": 9.5}]}, "inertial number I ="),
    ({"numerics": {"dt": 1e-3}}, "numerics.dt = 0.001 s is above the stability limit"),
    ({"output": {"history_every": 0}}, "output.history_every = 0 is out of range"),
    ({"runs": [{"sample": {"n": 300}}]}, "runs[0].name: every run needs a name"),
    ({"runs": [{"name": "a"}, {"name": "a"}]}, "run names must be unique"),
]


@pytest.mark.parametrize("data,message", BAD, ids=[m[:40] for _, m in BAD])
@failure_mode('a program with an unknown key, a wrong type or a value out of range',
              "one line naming the dotted key, what was given and the allowed range (with 'did you mean' for keys), exit 2, before anything runs")
def test_bad_programs_fail_clearly(data, message):
    data = {"name": "bad", "sample": {"n": 300, "mu_prep": 0.3}, **data} if "sample" not in data else {"name": "bad", **data}
    with pytest.raises(SpecError) as exc:
        for spec in program_from_dict(data).runs:
            build_plan(spec)
    assert message in str(exc.value)


# more bad inputs: every message must name the key and say what is allowed
BAD_MORE = [
    ({"material": {"nu_c": 0}}, ["material.nu_c = 0.0 is out of range", "allowed 0 < nu_c ≤ 10"]),
    ({"material": {"Ec": 200}}, ["material.Ec = 200.0 Pa is out of range", "allowed 100000 ≤ Ec ≤ 1e+12", "200 MPa is 200e6"]),
    ({"material": {"density": 2.65}}, ["material.density = 2.65 kg/m3", "allowed 100 ≤ density ≤ 30000", "quartz is 2650"]),
    ({"material": {"friction": 6}}, ["material.friction = 6.0 is out of range", "allowed 0 ≤ friction ≤ 5"]),
    ({"material": {"eta": -0.1}}, ["material.eta = -0.1 is out of range", "allowed 0 ≤ eta ≤ 5"]),
    ({"material": {"damping": 1.0}}, ["material.damping = 1.0 is out of range", "allowed 0 ≤ damping < 1"]),
    ({"grading": {"d50": 0.14}}, ["grading.d50 = 0.14 m is out of range", "allowed 1e-06 ≤ d50 ≤ 0.05", "0.14 mm is 0.14e-3"]),
    ({"grading": {"n_classes": 2.5}}, ["grading.n_classes: expected an integer, got float 2.5"]),
    ({"sample": {"n": 300, "mu_prep": 0.3, "p0": -100e3}}, ["sample.p0 = -100000.0 Pa is out of range", "allowed 1000 ≤ p0 ≤ 1e+09"]),
    ({"sample": {"n": 300, "mu_prep": 0.3, "p0": 200}}, ["sample.p0 = 200.0 Pa is out of range", "200 kPa is 200e3"]),
    ({"sample": {"n": 300, "mu_perp": 0.3}}, ["sample: unknown key 'mu_perp' (did you mean 'mu_prep'?)", "allowed keys:"]),
    ({"sample": {"n": 300.5, "mu_prep": 0.3}}, ["sample.n: expected an integer, got float 300.5"]),
    ({"sample": {"n": 300, "target_rd": 2.0}}, ["sample.target_rd = 2.0 is out of range", "allowed -0.5 ≤ target_rd ≤ 1.5"]),
    ({"sample": {"n": 300, "target_rd": 0.5, "target_e0": 0.7}}, ["sample: give target_e0 or target_rd, not both"]),
    ({"sample": {"n": 300, "mu_prep": 0.3, "target_e0": 0.7}}, ["sample: give mu_prep or a target density"]),
    ({"stages": [{"kind": "compress"}, {"kind": "drained", "eps_end": 0.1}]},
     ["stages[1]: unknown key 'eps_end' (did you mean 'eps_a_end'?)"]),
    ({"stages": [{"kind": "compress"}, {"kind": "drained", "eps_a_end": 0}]},
     ["stages[1].eps_a_end = 0.0 is out of range", "allowed 0 < eps_a_end ≤ 0.6"]),
    ({"stages": [{"kind": "compress"}, {"kind": "drained", "cell_pressure": 0}]},
     ["stages[1].cell_pressure = 0.0 Pa is out of range", "allowed 1000 ≤ cell_pressure"]),
    ({"stages": [{"kind": "compress", "max_steps": 0}]}, ["stages[0].max_steps = 0 is out of range", "allowed 1 ≤ max_steps"]),
    ({"stages": {"kind": "compress"}}, ["stages: expected a list of stage tables"]),
    ({"sample": {"n": 300, "mu_prep": 0.3, "p0": 5e3}, "stages": [{"kind": "compress"}, {"kind": "undrained", "rate": 2.0}]},
     ["stages[1].rate = 2.0 1/s gives inertial number I = 0.0143", "numerics.inertial_max = 0.01", "allowed rate ≤ 1.4"]),
    ({"numerics": {"dt": -1e-7}}, ["numerics.dt = -1e-07 s is out of range", "allowed 0 < dt"]),
    ({"numerics": {"max_overlap": 0}}, ["numerics.max_overlap = 0.0 is out of range", "allowed 0 < max_overlap ≤ 1"]),
    ({"numerics": {"remap": "z"}}, ["numerics.remap: 'z' is not one of 'x', 'v'"]),
    ({"output": {"dump_every": 0}},
     ["output.dump_every = 0 is out of range", "allowed 1 ≤ dump_every", "leave the key out for no dumps"]),
    ({"output": {"restart_each_stage": "yes"}}, ["output.restart_each_stage: expected true or false, got 'yes'"]),
    ({"seeds": "1"}, ["program.seeds: expected a non-empty list of integers"]),
    ({"runs": [{"name": "a", "sampel": {}}]}, ["runs[0]: unknown key 'sampel' (did you mean 'sample'?)"]),
    ({"runs": [{"name": "a", "material": {"Ec": -1.0}}]}, ["runs[0].material.Ec = -1.0 Pa is out of range"]),
    ({"runs": [{"name": "a", "stage_overrides": {"5": {"rate": 0.1}}}]}, ["runs[0].stage_overrides: no stage 5"]),
]


@pytest.mark.parametrize("data,parts", BAD_MORE, ids=[p[0][:40] for _, p in BAD_MORE])
def test_more_bad_programs_name_key_and_range(data, parts):
    data = {"name": "bad", "sample": {"n": 300, "mu_prep": 0.3}, **data}
    with pytest.raises(SpecError) as exc:
        for spec in program_from_dict(data).runs:
            build_plan(spec)
    for part in parts:
        assert part in str(exc.value), (part, str(exc.value))


def test_at_least_25_distinct_bad_inputs():
    keys = [repr(d) for d, _ in BAD] + [repr(d) for d, _ in BAD_MORE]
    assert len(set(keys)) == len(keys) >= 25


def test_python_api_gets_the_same_checks():
    """Specs built in Python (not from a program) are checked by build_plan before anything runs."""
    from lammps_triax.model.specs import Material, Output, RunSpec, Sample
    with pytest.raises(SpecError, match=r"material.Ec = -1.0 Pa is out of range"):
        build_plan(RunSpec(material=Material(Ec=-1.0), sample=Sample(n=300, mu_prep=0.3)))
    with pytest.raises(SpecError, match=r"sample.p0: expected a number, got str '200 kPa'"):
        build_plan(RunSpec(sample=Sample(n=300, mu_prep=0.3, p0="200 kPa")))
    with pytest.raises(SpecError, match=r"output.dump_every = 0 is out of range"):
        build_plan(RunSpec(sample=Sample(n=300, mu_prep=0.3), output=Output(dump_every=0)))


def test_cyclic_amplitude_above_monotonic_strength_warns():
    data = {"name": "c", "sample": {"n": 300, "mu_prep": 0.3},
            "stages": [{"kind": "compress"}, {"kind": "equilibrate"}, {"kind": "cyclic", "q_amp": 300e3}]}
    with pytest.warns(UserWarning, match=r"stages\[2\].q_amp: amplitude 300 kPa is above the sample's monotonic "
                                         r"strength M_e p′0 in triaxial extension = 187.7 kPa"):
        build_plan(program_from_dict(data).runs[0])
    data["stages"][2]["q_amp"] = 60e3  # CSR 0.15: no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        build_plan(program_from_dict(data).runs[0])


def test_shearing_at_the_preparation_friction_warns():
    """Only 'equilibrate' switches μ_prep to material.friction: a shear stage right after the
    compression would shear a dense (μ_prep = 0) sample frictionless."""
    data = {"name": "f", "sample": {"n": 300, "mu_prep": 0.0},
            "stages": [{"kind": "compress"}, {"kind": "drained", "rate": 0.5, "eps_a_end": 0.01}]}
    with pytest.warns(UserWarning, match=r"stages\[1\] \(drained\) shears at the preparation friction "
                                         r"μ_prep = 0, not material.friction = 0.34"):
        build_plan(program_from_dict(data).runs[0])
    data["stages"].insert(1, {"kind": "equilibrate"})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        build_plan(program_from_dict(data).runs[0])


def test_missing_lab_data_folder_and_unknown_lab_test(tmp_path, root):
    from lammps_triax.workflows.batch import check_lab_references
    from lammps_triax.lab.kfsdb import ENV_VAR, LabDatabase, LabDataMissing
    runs = program_from_dict({"name": "l", "sample": {"n": 300, "mu_prep": 0.3}, "compare_with": "TMD8"}).runs
    with pytest.raises(LabDataMissing, match=f"KFS lab database folder not found: {tmp_path / 'nope'}.*{ENV_VAR}"):
        LabDatabase(tmp_path / "nope")
    with pytest.warns(UserWarning, match=r"l.compare_with = 'TMD8': KFS lab database folder not found.*go ahead"):
        check_lab_references(runs, lab_dir=tmp_path / "nope")
    try:
        LabDatabase()
    except LabDataMissing:
        pytest.skip("no KFS database next to the repository")
    check_lab_references(runs)  # TMD8 exists
    bad = program_from_dict({"name": "l", "sample": {"n": 300, "mu_prep": 0.3}, "compare_with": "TMD99"}).runs
    with pytest.raises(SpecError, match=r"l.compare_with = 'TMD99' is not a test of the KFS lab database"):
        check_lab_references(bad)


@failure_mode('a program that is not valid TOML, or a missing program file',
              '`P: not valid TOML: ...` / `program file not found: P`, exit 2')
def test_bad_toml_and_missing_file(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text("name = \n")
    with pytest.raises(SpecError, match="not valid TOML"):
        load_program(p)
    with pytest.raises(SpecError, match="program file not found"):
        load_program(tmp_path / "nope.toml")


def test_cli_reports_bad_program(tmp_path, capsys):
    from lammps_triax.cli import main
    p = tmp_path / "bad.toml"
    p.write_text(textwrap.dedent("""
        name = "bad"
        [material]
        Ec = -5.0
    """))
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "material.Ec = -5.0 Pa is out of range" in err
    assert not (tmp_path / "o").exists()


def test_unreachable_relative_density_names_the_reachable_range(monkeypatch, tmp_path):
    """sample.target_rd beyond what mu_prep in [0, 0.51] reaches (the calibration of
    lammps_triax.workflows.preparation; e0(μ_prep) stood in by a line, limits fixed, no LAMMPS)."""
    import lammps_triax.workflows.preparation as prep
    from lammps_triax.model.specs import RunSpec
    monkeypatch.setattr(prep, "e0_at", lambda spec, mu, p, store, say=None: 0.60 + 0.4 * mu)
    monkeypatch.setattr(prep, "limits", lambda spec, settings, cache_dir, say=None: prep.Limits(
        "periodic", 300, 100e3, 0.55, 0.87, 0.0, 0.51))
    with pytest.raises(SpecError, match=r"target RD 1.2 \(e0 0.4860\) at 200 kPa is outside what mu_prep in "
                                        r"\[0, 0.51\] reaches for this sample: e0 from 0.6000 .* to 0.8040"):
        prep.calibrate(RunSpec(), target_rd=1.2, cache_dir=tmp_path)
