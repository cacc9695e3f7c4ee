"""Trust under damage: a resumed run over a damaged history.csv, run folders without a record,
forced reruns that are killed (issue 21, items 1 and 2).

The runs are tiny (150 spheres, the suite's fast compression, 1 % of shear: about 3 s each); the
reference is one uninterrupted run, and every damaged copy must end with its history byte for byte.
"""
import json
import shutil
import signal
import subprocess
import sys
import time

import pytest

from lammps_triax.runs.lock import RunFolderError
from lammps_triax.runs.folder import folder_status
from lammps_triax.runs.runner import run_spec
from lammps_triax.model.specs import Drained, Equilibrate, Output

from conftest import fast_compress, small_spec, with_fast_compress
from failure_modes import failure_mode


REPLACED = "previous_run"     # where a forced rerun keeps the run it replaces (runs.folder.REPLACED)


def tiny(name="t"):
    return small_spec(name, n=150, mu_prep=0.3, output=Output(history_every=200),
                      stages=(fast_compress(), Equilibrate(), Drained(rate=0.5, eps_a_end=0.01)))


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    folder = tmp_path_factory.mktemp("trust") / "ref"
    run_spec(tiny(), folder, progress=False)
    return folder


def record(folder):
    return json.loads((folder / "run.json").read_text())


def interrupted_copy(ref, dst, rows_of_stage3=3):
    """``ref`` as a run killed in its third stage: two stages recorded, part of the third's rows written."""
    shutil.copytree(ref, dst)
    rec = record(dst)
    text = (ref / "history.csv").read_bytes()
    keep = text.index(b"# stage 3:")
    tail = text[keep:].split(b"\n")
    (dst / "history.csv").write_bytes(text[:keep] + b"\n".join(tail[:rows_of_stage3 + 1]) + b"\n")
    (dst / rec["stages"][2]["restart"]).unlink()
    rec.update(status="running", stages=rec["stages"][:2])
    (dst / "run.json").write_text(json.dumps(rec))
    return dst


def resume(folder):
    with pytest.warns(UserWarning, match="run again from") as w:
        rec = run_spec(tiny(), folder, resume=True, progress=False)
    return rec, str(w[0].message)


@failure_mode("`--resume` of a run whose history.csv was deleted",
              "a warning names what was lost; the completed stages are run again from the start (their rows "
              "byte for byte as before) and the run completes")
def test_resume_rebuilds_a_deleted_history(ref, tmp_path):
    b = interrupted_copy(ref, tmp_path / "b")
    (b / "history.csv").unlink()
    rec, msg = resume(b)
    assert "history.csv is missing" in msg and "from the start" in msg, msg
    assert rec["status"] == "complete" and len(rec["stages"]) == 3
    assert (b / "history.csv").read_bytes() == (ref / "history.csv").read_bytes()


@failure_mode("`--resume` of a run whose history.csv was truncated in the middle of a row",
              "a warning; the stages from the damaged one on are run again from the restart before it, "
              "the history ends byte for byte as an uninterrupted run's")
def test_resume_rebuilds_a_history_truncated_mid_line(ref, tmp_path):
    b = interrupted_copy(ref, tmp_path / "b")
    cut = (b / "history.csv").read_bytes().index(b"# stage 2:") + 50          # inside stage 2's rows
    (b / "history.csv").write_bytes((b / "history.csv").read_bytes()[:cut])
    rec, msg = resume(b)
    assert "shorter than the rows of stage 2 (equilibrate)" in msg and "restart of stage 1" in msg, msg
    assert [r["from_stage"] for r in rec["resumes"]] == [2]
    assert (b / "history.csv").read_bytes() == (ref / "history.csv").read_bytes()


@failure_mode("`--resume` of a run whose history.csv holds a garbage row among the completed stages' rows",
              "a warning that the stage's rows were changed; they are computed again, the garbage is gone")
def test_resume_rebuilds_a_history_with_a_garbage_row(ref, tmp_path):
    b = interrupted_copy(ref, tmp_path / "b")
    lines = (b / "history.csv").read_text().split("\n")
    lines.insert(5, "garbage,,,")
    (b / "history.csv").write_text("\n".join(lines))
    rec, msg = resume(b)
    assert "rows of stage 1 (compress) in history.csv were changed" in msg, msg
    assert (b / "history.csv").read_bytes() == (ref / "history.csv").read_bytes()


@failure_mode("`--resume` of a complete run whose history.csv was deleted",
              "not skipped as complete: a warning, the run is computed again")
def test_resume_of_a_complete_run_with_a_lost_history_is_not_skipped(ref, tmp_path):
    b = tmp_path / "b"
    shutil.copytree(ref, b)
    (b / "history.csv").unlink()
    rec, msg = resume(b)
    assert rec["status"] == "complete" and (b / "history.csv").read_bytes() == (ref / "history.csv").read_bytes()


@failure_mode("a run folder holds history.csv, restarts or dumps but no run.json",
              "`lammps-triax: error: ... holds run files but no run.json ...`; nothing is touched; "
              "with --force they are kept in previous_run/ until the new run completes")
def test_foreign_data_are_refused_and_force_keeps_them_until_the_new_run_completes(ref, tmp_path):
    f = tmp_path / "f"
    f.mkdir()
    (f / "history.csv").write_text("mine\n")
    (f / "stage1_compress.restart").write_text("mine too\n")
    with pytest.raises(RunFolderError, match="holds run files but no run.json .*history.csv.*--force"):
        run_spec(tiny(), f, progress=False)
    assert (f / "history.csv").read_text() == "mine\n" and not (f / "run.json").exists()
    # a forced run that fails keeps them aside; one that completes replaces them
    from lammps_triax.model.specs import Compress
    from lammps_triax.lammps.driver import RunFailed
    with pytest.raises(RunFailed):
        run_spec(small_spec("t", n=150, stages=(Compress(max_steps=200),)), f, force=True, progress=False)
    assert (f / REPLACED / "history.csv").read_text() == "mine\n"
    assert (f / REPLACED / "stage1_compress.restart").read_text() == "mine too\n"
    assert run_spec(tiny(), f, force=True, progress=False)["status"] == "complete"
    assert not (f / REPLACED).exists()
    assert (f / "history.csv").read_bytes() == (ref / "history.csv").read_bytes()


#: the tiny run as a program for the CLI (two stages: a kill or Ctrl-C lands in the shear stage)
PROGRAM = with_fast_compress('name = "kf"\nsample = { n = 150, mu_prep = 0.3 }\noutput = { history_every = 200 }\n'
                             '[[stages]]\nkind = "compress"\n[[stages]]\nkind = "drained"\nrate = 0.5\n'
                             'eps_a_end = 0.01\n')


def cli(prog, out, *extra):
    return [sys.executable, "-m", "lammps_triax", "run", str(prog), "--out", str(out), "--quiet", *extra]


@pytest.fixture(scope="module")
def kf(tmp_path_factory):
    """The program and one uninterrupted run of it through the CLI (folder ``A/kf/kf``)."""
    base = tmp_path_factory.mktemp("kf")
    prog = base / "kf.toml"
    prog.write_text(PROGRAM)
    subprocess.run(cli(prog, base / "A"), check=True, capture_output=True)
    return prog, base / "A" / "kf" / "kf"


def start_and_wait(cmd, ready, timeout=60):
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while proc.poll() is None and not ready():
        assert time.time() - t0 < timeout
        time.sleep(0.01)
    return proc


@failure_mode("`run --force` over a complete run, killed (kill -9) before the new run completes",
              "the old complete run is intact in previous_run/, the new one is interrupted; `--resume` completes "
              "it and only then removes previous_run/")
def test_a_killed_forced_rerun_loses_neither_run(kf, tmp_path):
    prog, ref = kf
    run = tmp_path / "o" / "kf" / "kf"
    shutil.copytree(ref, run)
    old = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and p.name != ".lock"}
    proc = start_and_wait(cli(prog, tmp_path / "o", "--force"),
                          lambda: (run / REPLACED).exists() and (run / "run.json").exists())
    proc.send_signal(signal.SIGKILL)
    assert proc.wait() == -signal.SIGKILL
    assert {p.name: p.read_bytes() for p in (run / REPLACED).iterdir()} == old
    assert folder_status(run) == "interrupted"
    plain = subprocess.run(cli(prog, tmp_path / "o"), capture_output=True, text=True)
    assert plain.returncode == 1 and f"kept in {run / REPLACED}" in plain.stdout, plain.stdout
    subprocess.run(cli(prog, tmp_path / "o", "--resume"), check=True, capture_output=True)
    assert folder_status(run) == "complete" and not (run / REPLACED).exists()
    assert (run / "history.csv").read_bytes() == old["history.csv"]


@failure_mode("Ctrl-C (SIGINT) in the middle of a serial `run`",
              "within a chunk: one line `lammps-triax: interrupted; resume with --resume`, exit 130, run.json failed "
              "'interrupted (SIGINT / Ctrl-C)'; `--resume` gives the uninterrupted history byte for byte "
              "(before: the callback swallowed it and the run went on to 'complete')")
def test_ctrl_c_stops_the_run_with_one_line_and_resumes_bitwise(kf, tmp_path):
    prog, ref = kf
    run = tmp_path / "o" / "kf" / "kf"
    proc = start_and_wait(cli(prog, tmp_path / "o"),
                          lambda: (run / "history.csv").exists() and "# stage 2" in (run / "history.csv").read_text())
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (proc.returncode, err)
    assert err.strip().splitlines()[-1] == "lammps-triax: interrupted; resume with --resume" and "Traceback" not in err
    assert record(run)["status"] == "failed" and record(run)["reason"] == "interrupted (SIGINT / Ctrl-C)"
    subprocess.run(cli(prog, tmp_path / "o", "--resume"), check=True, capture_output=True)
    assert (run / "history.csv").read_bytes() == (ref / "history.csv").read_bytes()


# -- plot of runs that are not complete ------------------------------------------------------------

@failure_mode("`plot` of a failed or interrupted run",
              "`lammps-triax: warning: RUN: run failed: <reason>` in the terminal, and the same words in red on "
              "every figure (and in the PNG's Description)")
@pytest.mark.parametrize("status,reason,note", [("failed", "stage 3 (drained) failed at step 9: NaN", "run failed: stage 3"),
                                                ("running", None, "run interrupted")], ids=["failed", "interrupted"])
def test_plot_of_a_run_that_is_not_complete_says_so(ref, tmp_path, capsys, status, reason, note):
    from PIL import Image
    from lammps_triax.cli import main
    b = tmp_path / "b"
    shutil.copytree(ref, b)
    rec = record(b)
    rec.update(status=status, reason=reason)
    (b / "run.json").write_text(json.dumps(rec))
    assert main(["plot", str(b)]) == 0
    cap = capsys.readouterr()
    assert f"lammps-triax: warning: {b}: {note}" in cap.err, cap.err
    pngs = cap.out.split()
    assert pngs and all(note in Image.open(p).text["Description"] for p in pngs)
    assert main(["plot", str(ref), "--out", str(tmp_path / "f")]) == 0 and "warning" not in capsys.readouterr().err


@failure_mode("`plot --dumps` of a run without dumps", "`--dumps: RUN has no dumps (... output.dump_every writes them)`, exit 2")
def test_plot_dumps_without_dumps(ref, capsys):
    from lammps_triax.cli import main
    assert main(["plot", str(ref), "--dumps"]) == 2
    assert "has no dumps" in capsys.readouterr().err


# -- export over results, collect of data that do not match ---------------------------------------

@failure_mode("`export` into a deck folder that holds results of a deck that ran",
              "`... holds the results of a deck that ran (...); collect them or move them away, or use --force`, exit 1; "
              "nothing is written")
def test_export_over_results_is_refused(tmp_path, capsys):
    from lammps_triax.cli import main
    prog = tmp_path / "kf.toml"
    prog.write_text(PROGRAM)
    assert main(["export", str(prog), "--out", str(tmp_path / "d")]) == 0
    run = tmp_path / "d" / "kf" / "kf"
    (run / "history.csv").write_text("results\n")
    deck = (run / "in.lmp").read_bytes()
    prog.write_text(PROGRAM.replace("eps_a_end = 0.01", "eps_a_end = 0.02"))
    capsys.readouterr()
    assert main(["export", str(prog), "--out", str(tmp_path / "d")]) == 1
    assert "holds the results of a deck that ran (history.csv)" in capsys.readouterr().err
    assert (run / "in.lmp").read_bytes() == deck and (run / "history.csv").read_text() == "results\n"
    assert main(["export", str(prog), "--out", str(tmp_path / "d"), "--force"]) == 0
    assert not (run / "history.csv").exists() and (run / "in.lmp").read_bytes() != deck


@failure_mode("`collect` of results that do not match the deck's spec.json (a deck exported again over them)",
              "the run is collected as failed: 'the results do not match spec.json (stage 2 (drained) ended at "
              "eps_a = 0.01, the plan's eps_a_end is 0.02) ...'; `collect` exits 1")
def test_collect_checks_the_data_against_the_spec(tmp_path, capsys):
    from lammps_triax.cli import main
    from lammps_triax.runs.export import export_program
    prog = tmp_path / "kf.toml"
    prog.write_text(PROGRAM.replace("eps_a_end = 0.01", "eps_a_end = 0.02"))
    export_program(prog, tmp_path / "d")
    run = tmp_path / "d" / "kf" / "kf"
    (run / "log.lammps").write_text("STAGE_DONE 1 compress step 9000 eps_a 0.1 p 200000\n"
                                    "STAGE_DONE 2 drained step 14000 eps_a 0.01 p 200000\n")
    assert main(["collect", str(tmp_path / "d" / "kf")]) == 1
    rec = record(run)
    assert rec["status"] == "failed" and "do not match spec.json" in rec["reason"]
    assert "ended at eps_a = 0.01, the plan's eps_a_end is 0.02" in rec["reason"]
    (run / "log.lammps").write_text("STAGE_DONE 1 compress step 9000 eps_a 0.1 p 200000\n"
                                    "STAGE_DONE 2 drained step 14000 eps_a 0.0199999 p 200000\n")
    assert main(["collect", str(tmp_path / "d" / "kf")]) == 0 and record(run)["status"] == "complete"


# -- the cyclic verdict: a leg that never reaches the amplitude is no liquefaction -----------------

def _states(strain, reversals=()):
    """Synthetic cyclic stage: rows at steps 0, 10, ... with these axial strains (q, p′ rising, as
    a dense sample's), and the reversal states at the given row indices."""
    from lammps_triax.postprocess.cyclic import MEASURES, stage_states
    import pandas as pd
    n = len(strain)
    rows = pd.DataFrame({"step": range(0, 10 * n, 10), "q_kPa": [100.0 * i for i in range(n)],
                         "p_kPa": [200.0 + 30 * i for i in range(n)], "eps_a": strain, "Z": 5.0, "r_u": 0.1})
    rev = rows.iloc[list(reversals)].reset_index(drop=True)
    return stage_states(rows, rev, MEASURES["cyclic"]), MEASURES["cyclic"]


def test_double_amplitude_counts_only_between_reversals():
    from lammps_triax.postprocess.cyclic import NOT_REACHED, criteria_met, n_liq
    one_leg, m = _states([0.01 * i for i in range(9)])                   # 8 % in one leg, no reversal
    assert n_liq(one_leg, criteria_met(one_leg, 200.0, 0.95, 0.05, m))["eps_da"] == NOT_REACHED
    # reversal at +3 %, then down to −3 %: a double amplitude of 6 % in leg 2 (cycle 1)
    two_legs, m = _states([0.0, 0.01, 0.02, 0.03, 0.01, -0.01, -0.03], reversals=[3])
    hit = n_liq(two_legs, criteria_met(two_legs, 200.0, 0.95, 0.05, m))["eps_da"]
    assert hit == {"cycle": 1, "leg": 2, "step": 60}


@failure_mode("a cyclic stage whose q_amp the sample cannot reach (dense sample, q_amp 5 MPa)",
              "the run fails: 'a cyclic loading leg used its whole reversal budget (leg_max_strain) ...', "
              "never 'liquefied' by eps_da after one monotonic leg")
def test_unreachable_amplitude_is_a_failed_leg_not_liquefaction(tmp_path):
    from lammps_triax.lammps.driver import RunFailed
    from lammps_triax.model.specs import Cyclic
    spec = small_spec("dense", n=150, mu_prep=0.0, output=Output(history_every=500),
                      stages=(fast_compress(), Equilibrate(),
                              Cyclic(q_amp=5e6, rate=2.0, leg_max_strain=0.06, eps_da_liq=0.05, halt_every=10)))
    with pytest.raises(RunFailed, match="reversal budget"):
        run_spec(spec, tmp_path, progress=False)
    rec = record(tmp_path)
    assert rec["status"] == "failed" and rec["failed_stage"] == 3 and "summary" not in rec


# -- a study survives a failing test ---------------------------------------------------------------

@failure_mode("a diagnosis in which every baseline run of one test fails (e.g. the overlap guard of a dense undrained test)",
              "the test is left out with a line in report.md ('Left out') and the log; the other tests are diagnosed "
              "(before: a RuntimeError traceback after the whole baseline, nothing written)")
def test_a_diagnosis_leaves_out_a_test_whose_runs_failed(tmp_path):
    import numpy as np
    import pandas as pd
    from lammps_triax.discrepancy.design import baseline_spec
    from lammps_triax.discrepancy.options import Options
    from lammps_triax.discrepancy.study import Study
    from lammps_triax.discrepancy.synthetic import SyntheticTest, write_measured
    from lammps_triax.lab.kfsdb import LabDatabase
    from lammps_triax.workflows.sweep import SweepResult
    from conftest import ROOT
    ea = np.linspace(0, 0.05, 51)
    tests = []
    for tid, kind, p0 in (("TMD1", "drained", 200.0), ("TMD2", "drained", 100.0), ("TMU1", "undrained", 200.0)):
        q = 3 * p0 * np.tanh(ea / 0.004)
        c = pd.DataFrame({"eps_a": ea, "eps_v": 0.3 * ea - 5 * ea ** 2, "q_kPa": q, "p_kPa": p0 + q / 3,
                          "u_kPa": np.nan, "e": 0.7})
        tests.append(SyntheticTest(tid, kind, c if kind == "drained" else c.assign(eps_v=np.nan), 0.7, 0.5))
    db = LabDatabase(write_measured(tmp_path / "m", tests))
    lab = [db.load(t.id) for t in tests]
    logged = []

    def simulate(specs, out, jobs):   # every run of TMU1 trips the overlap guard; the others give seed-scattered curves
        res = []
        for spec in specs:
            folder = out / f"{spec.name}-0123"
            if spec.compare_with == "TMU1":
                res.append(SweepResult(spec, folder, "failed", error="stage 3 (undrained) failed at step 9000: largest "
                                       "overlap is 0.152 of the smaller radius of its contact"))
                continue
            c = db.load(spec.compare_with).curve
            h = pd.concat([pd.DataFrame({"stage": ["compress"], "eps_a": [0.0], "eps_v": [0.0], "q_kPa": [0.0],
                                         "p_kPa": [c.p_kPa.iloc[0]], "e": [0.7]}),
                           c.assign(stage=spec.stages[-1].kind, q_kPa=c.q_kPa * (1 + 0.01 * spec.sample.seed))],
                          ignore_index=True)
            res.append(SweepResult(spec, folder, "complete", _history=h))
        return res
    study = Study(lab, baseline_spec(ROOT / "programs/diagnose/kfs_thesis.toml")[0], tmp_path / "out",
                  Options(calibrate=["TMD1"], seeds=(1, 2, 3)), log=logged.append, simulate=simulate)
    for t in study.tests:
        t.mu_prep = 0.1
    study.baseline()
    assert [t.id for t in study.tests] == ["TMD1", "TMD2"]
    assert study.dropped == ["TMU1: left out, 0 of 3 baseline runs completed (TMU1_base_s1-0123: stage 3 (undrained) "
                             "failed at step 9000: largest overlap is 0.152 of the smaller radius of its contact; "
                             "TMU1_base_s2-0123: stage 3 (undrained) failed at step 9000: largest overlap is 0.152 of "
                             "the smaller radius of its contact; TMU1_base_s3-0123: stage 3 (undrained) failed at "
                             "step 9000: largest overlap is 0.152 of the smaller radius of its contact)"]
    assert logged == [f"  {study.dropped[0]}"]


def test_features_no_signature_covers_are_left_out_for_every_candidate():
    import numpy as np
    import pandas as pd
    from lammps_triax.discrepancy.discrepancies import drop_unsigned_features
    d = pd.Series({"A:q": 2.0, "A:E": -1.0, "B:q": 3.0, "B:E": np.nan})
    sig = {"mu": pd.Series({"A:q": 1.0, "A:E": 0.5, "B:q": np.nan, "B:E": np.nan}),
           "Ec": pd.Series({"A:q": 0.1, "A:E": 2.0, "B:q": np.nan, "B:E": 1.0})}
    kept, sigs, lost = drop_unsigned_features(d, sig)
    assert list(kept.index) == ["A:q", "A:E"] and lost == ["B:q"]           # B:E was no discrepancy anyway
    assert {k: list(v.index) for k, v in sigs.items()} == {"mu": ["A:q", "A:E"], "Ec": ["A:q", "A:E"]}
    none, sigs, _ = drop_unsigned_features(d, {"mu": sig["mu"] * np.nan})
    assert sigs == {} and len(none) == 0
