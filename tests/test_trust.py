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
import textwrap
import time

import pytest

from lammps_triax.engine.runner import RunFolderError, folder_status, run_spec
from lammps_triax.specs import Drained, Equilibrate, Output

from conftest import fast_compress, small_spec, with_fast_compress
from failure_modes import failure_mode


REPLACED = "previous_run"     # where a forced rerun keeps the run it replaces (runner.REPLACED)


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
    from lammps_triax.specs import Compress
    from lammps_triax.engine.driver import RunFailed
    with pytest.raises(RunFailed):
        run_spec(small_spec("t", n=150, stages=(Compress(max_steps=200),)), f, force=True, progress=False)
    assert (f / REPLACED / "history.csv").read_text() == "mine\n"
    assert (f / REPLACED / "stage1_compress.restart").read_text() == "mine too\n"
    assert run_spec(tiny(), f, force=True, progress=False)["status"] == "complete"
    assert not (f / REPLACED).exists()
    assert (f / "history.csv").read_bytes() == (ref / "history.csv").read_bytes()


PROGRAM = with_fast_compress(textwrap.dedent("""
    name = "kf"
    [sample]
    n = 150
    mu_prep = 0.3
    [output]
    history_every = 200
    [[stages]]
    kind = "compress"
    [[stages]]
    kind = "drained"
    rate = 0.5
    eps_a_end = 0.01
"""))


@failure_mode("`run --force` over a complete run, killed (kill -9) before the new run completes",
              "the old complete run is intact in previous_run/, the new one is interrupted; `--resume` completes "
              "it and only then removes previous_run/")
def test_a_killed_forced_rerun_loses_neither_run(tmp_path):
    prog = tmp_path / "kf.toml"
    prog.write_text(PROGRAM)
    cli = [sys.executable, "-m", "lammps_triax", "run", str(prog), "--out", str(tmp_path / "o"), "--quiet"]
    subprocess.run(cli, check=True, capture_output=True)
    run = tmp_path / "o" / "kf" / "kf"
    old = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and p.name != ".lock"}
    proc = subprocess.Popen(cli + ["--force"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.time()
    while proc.poll() is None and not ((run / REPLACED).exists() and (run / "run.json").exists()):
        assert time.time() - t0 < 60
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    assert proc.wait() == -signal.SIGKILL
    assert {p.name: p.read_bytes() for p in (run / REPLACED).iterdir()} == old
    assert folder_status(run) == "interrupted"
    plain = subprocess.run(cli, capture_output=True, text=True)
    assert plain.returncode == 1 and f"kept in {run / REPLACED}" in plain.stdout, plain.stdout
    subprocess.run(cli + ["--resume"], check=True, capture_output=True)
    assert folder_status(run) == "complete" and not (run / REPLACED).exists()
    assert (run / "history.csv").read_bytes() == old["history.csv"]


# -- the cyclic verdict: a leg that never reaches the amplitude is no liquefaction -----------------

def _states(strain, reversals=()):
    """Synthetic cyclic stage: rows at steps 0, 10, ... with these axial strains (q, p′ rising, as
    a dense sample's), and the reversal states at the given row indices."""
    from lammps_triax.cyclic import MEASURES, stage_states
    import pandas as pd
    n = len(strain)
    rows = pd.DataFrame({"step": range(0, 10 * n, 10), "q_kPa": [100.0 * i for i in range(n)],
                         "p_kPa": [200.0 + 30 * i for i in range(n)], "eps_a": strain, "Z": 5.0, "r_u": 0.1})
    rev = rows.iloc[list(reversals)].reset_index(drop=True)
    return stage_states(rows, rev, MEASURES["cyclic"]), MEASURES["cyclic"]


def test_double_amplitude_counts_only_between_reversals():
    from lammps_triax.cyclic import NOT_REACHED, criteria_met, n_liq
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
    from lammps_triax.engine.driver import RunFailed
    from lammps_triax.specs import Cyclic
    spec = small_spec("dense", n=150, mu_prep=0.0, output=Output(history_every=500),
                      stages=(fast_compress(), Equilibrate(),
                              Cyclic(q_amp=5e6, rate=2.0, leg_max_strain=0.06, eps_da_liq=0.05, halt_every=10)))
    with pytest.raises(RunFailed, match="reversal budget"):
        run_spec(spec, tmp_path, progress=False)
    rec = record(tmp_path)
    assert rec["status"] == "failed" and rec["failed_stage"] == 3 and "summary" not in rec
