"""Interrupt and resume: ``kill -9`` in the middle of a shear stage, then ``lammps-triax run --resume``.

The resumed run must equal an uninterrupted run of the same program: the completed stages'
history rows and restart files byte for byte, and the redone stage complete.  (Measured: the
redone stage is also bitwise identical; only the bookkeeping of pair_style granular's stored
models in its restart file differs, not the atom or contact state, which is compared here.)
"""
import json
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from lammps_triax.lammps.plan import build_plan
from lammps_triax.runs.folder import folder_status
from lammps_triax.model.program import load_program

from failure_modes import failure_mode
from conftest import with_fast_compress
from test_restart_history import assert_same_contacts, contact_state

PROGRAM = with_fast_compress(textwrap.dedent("""
    name = "kr"
    [sample]
    n = 150
    mu_prep = 0.3
    [output]
    history_every = 500
    [[stages]]
    kind = "compress"
    [[stages]]
    kind = "equilibrate"          # changes the friction: the resumed stage must get 0.34, not mu_prep
    [[stages]]
    kind = "drained"
    rate = 0.25
    eps_a_end = 0.04
"""))


KILL_AT_ROW = 40  # of the shear stage's 85 history rows (42,000 steps): killed about half way


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "lammps_triax", "run", *map(str, args), "--quiet"]


def shear_rows(history) -> int:
    try:
        text = history.read_text()
    except OSError:
        return 0
    return text.split("# stage 3:", 1)[1].count("\n") - 1 if "# stage 3:" in text else 0


def run_until(cmd, history, rows, timeout=300):
    """Start ``cmd`` and return it once ``history`` holds ``rows`` rows of the shear stage."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while proc.poll() is None and shear_rows(history) < rows:
        assert time.time() - t0 < timeout, "the shear stage never started"
        time.sleep(0.01)
    return proc


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("resume")
    prog = base / "kr.toml"
    prog.write_text(PROGRAM)
    out = {"prog": prog}
    # uninterrupted reference; while it shears, a second program aims at the same run folder
    a = base / "A" / "kr" / "kr"
    proc = run_until(cli(prog, "--out", base / "A"), a / "history.csv", 2)
    second = subprocess.run(cli(prog, "--out", base / "A", "--force"), capture_output=True, text=True)
    out["second"] = (second.returncode, second.stdout + second.stderr, proc.poll())
    assert proc.wait() == 0, proc.stderr.read()
    out["A"] = a
    # the same program, killed with SIGKILL in the middle of its shear stage
    b = base / "B" / "kr" / "kr"
    proc = run_until(cli(prog, "--out", base / "B"), b / "history.csv", KILL_AT_ROW)
    proc.send_signal(signal.SIGKILL)
    out["killed_rc"] = proc.wait()
    out["killed_status"] = folder_status(b)
    out["killed_record"] = json.loads((b / "run.json").read_text())
    out["killed_rows"] = shear_rows(b / "history.csv")
    plain = subprocess.run(cli(prog, "--out", base / "B"), capture_output=True, text=True)
    out["plain"] = (plain.returncode, plain.stdout + plain.stderr)
    t0 = time.perf_counter()
    resumed = subprocess.run(cli(prog, "--out", base / "B", "--resume"), capture_output=True, text=True)
    out["resume_wall_s"] = time.perf_counter() - t0
    out["resumed"] = (resumed.returncode, resumed.stdout + resumed.stderr)
    out["B"] = b
    again = subprocess.run(cli(prog, "--out", base / "B", "--resume"), capture_output=True, text=True)
    out["again"] = (again.returncode, again.stdout + again.stderr)
    return out


@failure_mode('a second program writing into a run folder that a running run holds',
              '`... is in use by process PID on HOST: a second program may not write into the same run folder`, exit 1')
def test_second_program_is_refused_while_a_run_is_going(runs):
    rc, msg, first_rc = runs["second"]
    assert first_rc is None, "the first run had already finished: the lock was not tested"
    assert rc == 1 and "in use by process" in msg and "same run folder" in msg, msg


@failure_mode('a run killed outright (kill -9, power cut), then `run` again without --resume',
              '`... holds a interrupted run; use --resume to continue it or --force to start again`, exit 1')
def test_killed_run_is_seen_as_interrupted(runs):
    assert runs["killed_rc"] == -signal.SIGKILL, "the run finished before it was killed"
    assert runs["killed_status"] == "interrupted"
    rec = runs["killed_record"]
    assert rec["status"] == "running" and [s["label"] for s in rec["stages"]] == ["compress", "equilibrate"]
    assert runs["killed_rows"] >= KILL_AT_ROW
    rc, msg = runs["plain"]
    assert rc == 1 and "interrupted run" in msg and "--resume" in msg, msg


@failure_mode('`--resume` of a run killed with kill -9 in its shear stage',
              "continues from the last completed stage's restart; the history is byte for byte an uninterrupted run's")
def test_resume_completes_and_equals_uninterrupted_run(runs):
    rc, msg = runs["resumed"]
    assert rc == 0, msg
    a, b = runs["A"], runs["B"]
    rec_a = json.loads((a / "run.json").read_text())
    rec_b = json.loads((b / "run.json").read_text())
    assert rec_b["status"] == "complete" and rec_b["reason"] is None
    assert [r["from_stage"] for r in rec_b["resumes"]] == [3]
    assert [s["label"] for s in rec_b["stages"]] == ["compress", "equilibrate", "drained"]
    # completed stages: history rows and restart files byte for byte
    ha, hb = (a / "history.csv").read_text(), (b / "history.csv").read_text()
    cut = ha.index("# stage 3:")
    assert hb[:cut] == ha[:cut]
    for st in rec_a["stages"][:2]:
        assert (a / st["restart"]).read_bytes() == (b / st["restart"]).read_bytes(), st["restart"]
        assert st == next(s for s in rec_b["stages"] if s["index"] == st["index"]) | {"wall_s": st["wall_s"]}
    # the redone stage is complete: same steps, same end strain, one title line, as many rows
    sa, sb = rec_a["stages"][2], rec_b["stages"][2]
    assert sb["complete"] and sb["steps"] == sa["steps"] and sb["end_step"] == sa["end_step"]
    assert sb["eps_a"] == pytest.approx(0.04, rel=1e-3)
    assert hb.count("# stage 3:") == 1 and hb[cut:].count("\n") == ha[cut:].count("\n")
    # measured: it is bitwise identical too (same state read back, same operations)
    assert hb == ha
    assert {k: sb[k] for k in ("e", "p", "q", "Z")} == {k: sa[k] for k in ("e", "p", "q", "Z")}


def test_redone_stage_restart_holds_the_same_state(runs, tmp_path):
    from lammps_triax.lammps.driver import LammpsSession
    from lammps_triax.runs.runner import continue_from_restart
    plan = build_plan(load_program(runs["prog"]).runs[0])
    states = []
    for folder in (runs["A"], runs["B"]):
        s = LammpsSession(plan, tmp_path, log_name=f"log.{folder.parent.parent.name}.lammps")
        continue_from_restart(s, str(folder / "stage3_drained.restart"), after_stage=3)
        states.append(contact_state(s.lmp))
        s.close()
    assert_same_contacts(*states)


def test_resume_skips_a_complete_run(runs):
    rc, msg = runs["again"]
    assert rc == 0 and "complete" in msg
    rec = json.loads((runs["B"] / "run.json").read_text())
    assert len(rec["resumes"]) == 1
