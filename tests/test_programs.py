"""Programs and specs: good ones load, bad ones fail before anything runs, with a clear message."""
import textwrap

import pytest

from lammps_triax.engine.plan import build_plan
from lammps_triax.program import load_program, program_from_dict
from lammps_triax.validation import SpecError


def test_shipped_programs_load_and_plan(root):
    for path in sorted((root / "programs").rglob("*.toml")):
        prog = load_program(path)
        assert prog.runs, path
        for spec in prog.runs:
            plan = build_plan(spec)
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
def test_bad_programs_fail_clearly(data, message):
    data = {"name": "bad", "sample": {"n": 300, "mu_prep": 0.3}, **data} if "sample" not in data else {"name": "bad", **data}
    with pytest.raises(SpecError) as exc:
        for spec in program_from_dict(data).runs:
            build_plan(spec)
    assert message in str(exc.value)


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
