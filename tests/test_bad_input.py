"""Bad input: one clear line (``lammps-triax: error: ...``, exit 2) before anything runs, for every
command (issue 21, item 3).  No simulation: the commands are called in-process, and for
``diagnose`` the sweep that would run the first compression is replaced by one that fails the test.
"""
import textwrap

import numpy as np
import pandas as pd
import pytest

from lammps_triax.cli import main

from failure_modes import failure_mode

GOOD = textwrap.dedent("""
    name = "g"
    sample = { n = 150, mu_prep = 0.3 }
    [[stages]]
    kind = "compress"
""")


def one_line_error(capsys, *argv) -> str:
    """Run the CLI; it must exit 2 with one ``lammps-triax: error:`` line and no traceback."""
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2, (rc, err)
    assert err.startswith("lammps-triax: error: ") and "\n" not in err and "Traceback" not in err, err
    return err


@pytest.fixture
def prog(tmp_path):
    def write(text, name="p.toml", binary=False):
        p = tmp_path / name
        p.write_bytes(text) if binary else p.write_text(text)
        return p
    return write


# -- programs ------------------------------------------------------------------------------------

@failure_mode("a program file that is not UTF-8 (run, show)", "`lammps-triax: error: P: not a text program (TOML must be UTF-8; byte 0 is not)`, exit 2")
@pytest.mark.parametrize("command", ["run", "show"])
def test_program_that_is_not_utf8(capsys, prog, command):
    p = prog(b"\xff\xfe name = 1", binary=True)
    assert "TOML must be UTF-8" in one_line_error(capsys, command, p)


@failure_mode("`show` given a folder where a program file is expected", "`... is a folder, not a program file (TOML)`, exit 2")
def test_show_of_a_folder(capsys, tmp_path):
    assert "is a folder, not a program file" in one_line_error(capsys, "show", tmp_path)


@failure_mode("an empty program file", "`... the program is empty (give at least its [[stages]] ...)`, exit 2 (it used to start a default 1000-sphere run)")
def test_empty_program_is_refused(capsys, prog):
    assert "the program is empty" in one_line_error(capsys, "run", prog(""), "--out", prog("").parent / "o")


@failure_mode("`stage_overrides` with a key that is not a stage index", "`runs[0].stage_overrides: key 'a' is not a stage index (0, 1, ...)`, exit 2")
@pytest.mark.parametrize("command", ["run", "show"])
def test_stage_overrides_with_a_non_integer_key(capsys, prog, command):
    p = prog(GOOD + '[[runs]]\nname = "x"\nstage_overrides = { a = { kind = "drained" } }\n')
    assert "key 'a' is not a stage index" in one_line_error(capsys, command, p)


SHOW_AS_RUN = [
    ('sample = { n = 300, side = 1e-4 }', "is too large for the box"),
    ('sample = { n = 300, mu_prep = 0.1, target_rd = 0.5 }', "not both"),
    ('sample = { n = 300, boundary = "walls" }', "simple shear tilts a periodic cell"),
]


@failure_mode("`show` of a program that `run` refuses (box too small for n, mu_prep with a target density, dss with walls)",
              "the same one-line error as `run` (one validation path), exit 2")
@pytest.mark.parametrize("sample,msg", SHOW_AS_RUN, ids=["box", "mu_and_target", "dss_walls"])
def test_show_refuses_what_run_refuses(capsys, prog, tmp_path, sample, msg):
    p = prog(f'name = "s"\n{sample}\n[[stages]]\nkind = "compress"\n[[stages]]\nkind = "dss"\n'
             if "walls" in sample else f'name = "s"\n{sample}\n[[stages]]\nkind = "compress"\n')
    shown = one_line_error(capsys, "show", p)
    assert msg in shown
    assert one_line_error(capsys, "run", p, "--out", tmp_path / "o") == shown


@failure_mode("`run --jobs 0`", "`--jobs 0: give at least 1 ...`, exit 2")
def test_jobs_below_one(capsys, prog, tmp_path):
    assert "--jobs 0: give at least 1" in one_line_error(capsys, "run", prog(GOOD), "--jobs", 0, "--out", tmp_path / "o")


@failure_mode("Ctrl-C (SIGINT) during `run`", "one line `lammps-triax: interrupted; resume with --resume`, exit 130 (no KeyboardInterrupt traceback); run.json says failed: interrupted (SIGINT / Ctrl-C)")
def test_ctrl_c_is_one_line(capsys, prog, tmp_path, monkeypatch):
    import lammps_triax.cli.run as run_command

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(run_command, "run_program", interrupted)
    assert main(["run", str(prog(GOOD)), "--out", str(tmp_path / "o")]) == 130
    assert capsys.readouterr().err.strip() == "lammps-triax: interrupted; resume with --resume"


# -- limits, bench -------------------------------------------------------------------------------

@failure_mode("`limits --p 0`", "`--p = 0.0 Pa is out of range: allowed 1000 ≤ --p ≤ 1e+09 (the pressure of e_min and e_max, ...)`, exit 2")
def test_limits_at_zero_pressure(capsys, tmp_path):
    assert "--p = 0.0 Pa is out of range" in one_line_error(capsys, "limits", "--p", 0, "--out", tmp_path)


@failure_mode("`limits` with a `--curve` that starts below `--p` or decreases", "`--curve ...: give increasing pressures that start at --p ...`, exit 2")
@pytest.mark.parametrize("curve", [["50e3", "100e3"], ["100e3", "80e3"]], ids=["below", "decreasing"])
def test_limits_curve_below_p(capsys, tmp_path, curve):
    assert "give increasing pressures that start at --p" in one_line_error(capsys, "limits", "--curve", *curve,
                                                                            "--out", tmp_path)


@failure_mode("`bench --steps -5`", "`--steps -5: give at least 1`, exit 2")
def test_bench_negative_steps(capsys, tmp_path):
    assert "--steps -5: give at least 1" in one_line_error(capsys, "bench", "--steps", -5, "--out", tmp_path)


# -- diagnose ------------------------------------------------------------------------------------

@pytest.fixture
def measured(tmp_path):
    """A tidy KFS-layout folder of two synthetic tests (a drained and an undrained one)."""
    from lammps_triax.discrepancy.synthetic import SyntheticTest, write_measured
    ea = np.linspace(0, 0.05, 51)
    q = 300 * np.tanh(ea / 0.004)
    dr = pd.DataFrame({"eps_a": ea, "eps_v": 0.3 * ea - 5 * ea ** 2, "q_kPa": q, "p_kPa": 100 + q / 3,
                       "u_kPa": np.nan, "e": 0.7})
    und = dr.assign(eps_v=np.nan, p_kPa=100 - q / 10)
    return write_measured(tmp_path / "m", [SyntheticTest("TMD1", "drained", dr, 0.7, 0.5),
                                           SyntheticTest("TMU1", "undrained", und, 0.66, 0.6)])


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail the test if a diagnosis gets as far as its first simulation."""
    import lammps_triax.workflows.sweep as sweep

    def refuse(*a, **k):
        raise AssertionError("a simulation was started before the inputs were checked")
    monkeypatch.setattr(sweep, "run_specs", refuse)


BASELINE = "programs/diagnose/kfs_thesis.toml"
DIAGNOSE = [
    (["--tests", "TMD9"], "test id 'TMD9' unknown (did you mean 'TMD1'?)"),
    (["--tests"], "--tests: give at least one test id"),
    (["--calibrate", "TMX"], "calibration test 'TMX' unknown"),
    (["--calibrate", "TMD1", "TMU1"], "leave at least one out for the held-out gain"),
    (["--target-tests", "TMX"], "target test 'TMX' unknown"),
    (["--target-tests", "TMU1"], "--target-tests TMU1: undrained"),
    (["--mechanisms", "frictoin"], "mechanism 'frictoin' unknown"),
    (["--mechanisms", "particle_shape"], "mechanism 'particle_shape' cannot be run"),
    (["--seeds", "1"], "--seeds 1: give at least two different seeds"),
    (["--max-strain", "-0.1"], "--max-strain -0.1: give an axial strain in (0, 0.5]"),
    (["--rate", "-1"], "--rate -1.0: give a positive number"),
    (["--mu-grid", "0.3"], "--mu-grid 0.3: give at least two increasing preparation frictions"),
    (["--mu-grid", "0.3", "0.1"], "--mu-grid 0.3 0.1: give at least two increasing"),
    (["--jobs", "0"], "--jobs 0: give at least 1"),
]


@failure_mode("`diagnose` with unknown test or calibration ids, unknown or undrained --target-tests, an empty --tests, "
              "unknown or non-runnable mechanisms, one seed, "
              "a negative --max-strain or --rate, an --mu-grid that cannot bracket, --jobs 0",
              "one line naming the argument (with 'did you mean' for ids), exit 2, before the first compression")
@pytest.mark.parametrize("args,msg", DIAGNOSE, ids=[a[0][0].lstrip("-") + str(i) for i, a in enumerate(DIAGNOSE)])
def test_diagnose_arguments_checked_before_any_simulation(capsys, root, measured, no_simulation, tmp_path, args, msg):
    err = one_line_error(capsys, "diagnose", measured, "--baseline", root / BASELINE, "--out", tmp_path / "o", *args)
    assert msg in err, err


@failure_mode("`diagnose --out` naming a file, or a measured-data folder that does not exist",
              "`--out F is a file; give a folder ...` / `measured data folder not found: ...`, exit 2")
def test_diagnose_paths(capsys, root, measured, no_simulation, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    assert "is a file" in one_line_error(capsys, "diagnose", measured, "--baseline", root / BASELINE, "--out", f)
    assert "measured data folder not found" in one_line_error(capsys, "diagnose", tmp_path / "none", "--baseline",
                                                              root / BASELINE, "--out", tmp_path / "o")


@failure_mode("measured data: tests.csv without e0 for an undrained test (void-ratio matching)",
              "`TMU1: no e0 in tests.csv (an undrained curve holds no void ratio); give it, or use --matching relative_density`, exit 2")
def test_undrained_test_without_e0(capsys, root, measured, no_simulation, tmp_path):
    t = pd.read_csv(measured / "tests.csv")
    t.loc[t.test_id == "TMU1", "e0"] = np.nan
    t.to_csv(measured / "tests.csv", index=False)
    err = one_line_error(capsys, "diagnose", measured, "--baseline", root / BASELINE, "--out", tmp_path / "o",
                         "--matching", "void_ratio")
    assert "TMU1: no e0 in tests.csv" in err


@failure_mode("measured data: a curve file that is missing", "`KFS database file 'TMD/TMD1.csv' not found ...`, exit 2")
def test_missing_curve_file(capsys, root, measured, no_simulation, tmp_path):
    (measured / "TMD" / "TMD1.csv").unlink()
    assert "TMD1.csv" in one_line_error(capsys, "diagnose", measured, "--baseline", root / BASELINE,
                                        "--out", tmp_path / "o")


@failure_mode("measured data: tests.csv without a csv column", "the curve file is found by the KFS layout (<type>/<test_id>.csv); nothing changes")
def test_tests_csv_without_csv_column(measured):
    from lammps_triax.lab.kfsdb import LabDatabase
    before = LabDatabase(measured).load("TMU1").curve
    t = pd.read_csv(measured / "tests.csv")
    t.drop(columns=["csv"]).to_csv(measured / "tests.csv", index=False)
    pd.testing.assert_frame_equal(LabDatabase(measured).load("TMU1").curve, before)


@failure_mode("measured data: non-numeric cells and NaN rows in a curve",
              "a warning naming the rows; they are dropped, and the diagnosis report lists them under 'Left out'")
def test_non_numeric_rows_are_dropped_and_reported(measured):
    from lammps_triax.discrepancy.design import baseline_spec
    from lammps_triax.discrepancy.study import Study
    from lammps_triax.lab.kfsdb import LabDatabase
    from conftest import ROOT
    f = measured / "TMD" / "TMD1.csv"
    d = pd.read_csv(f).astype(object)
    clean = LabDatabase(measured).load("TMD1").curve
    d.iloc[4, 0] = "n/a"
    d.iloc[9, d.columns.get_loc("q_kPa")] = np.nan
    d.to_csv(f, index=False)
    with pytest.warns(UserWarning, match=r"TMD1: 2 rows of TMD/TMD1.csv .* dropped \(data rows 5, 10\)"):
        lt = LabDatabase(measured).load("TMD1")
    pd.testing.assert_frame_equal(lt.curve, clean.drop(index=[4, 9]).reset_index(drop=True))
    study = Study([lt], baseline_spec(ROOT / BASELINE)[0], measured / "out")
    assert study.dropped == ["TMD1: data rows 5, 10 of TMD/TMD1.csv are not numbers (dropped)"]


# -- plot ----------------------------------------------------------------------------------------

@failure_mode("`plot` of a folder whose history.csv is empty or header-only", "`... holds no rows (empty or header only): nothing to plot`, exit 2")
@pytest.mark.parametrize("text", ["", "step,time_s,stage,eps_a\n# stage 1: compress\n"], ids=["empty", "header"])
def test_plot_of_an_empty_history(capsys, tmp_path, text):
    (tmp_path / "history.csv").write_text(text)
    assert "holds no rows" in one_line_error(capsys, "plot", tmp_path)


@failure_mode("`plot` of a folder that is not a run folder", "`... is not a run folder: no history.csv`, exit 2")
def test_plot_of_a_folder_without_history(capsys, tmp_path):
    assert "not a run folder" in one_line_error(capsys, "plot", tmp_path)
