"""Runs that go wrong stop with a clear reason and keep their files; run folders are safe.

Covered: a forced blow-up (time step far above the stability limit, bypassing validation), the
run-time guards (overlap, kinetic-energy jump, servo budget), SIGTERM, the run-folder lock,
complete runs never overwritten without force, atomic writes, bitwise reproducibility of a
serial run and the versions recorded in run.json.
"""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from lammps_triax.lammps.driver import RunFailed
from lammps_triax.lammps.plan import build_plan
from lammps_triax.runs.lock import RunFolderError, RunLock
from lammps_triax.runs.folder import folder_status
from lammps_triax.runs.runner import run_spec
from lammps_triax.postprocess.history import read_history
from lammps_triax.io import atomic_output, atomic_write_json
from lammps_triax.model.specs import Compress, Drained, Numerics, Output, Sample

from failure_modes import failure_mode
from conftest import small_spec

HIST = 200


def tiny(name="r", seed=1, **kw):
    kw.setdefault("output", Output(history_every=HIST))
    return small_spec(name, n=150, mu_prep=0.3, seed=seed,
                      stages=kw.pop("stages", (Compress(), Drained(rate=0.5, eps_a_end=0.01))), **kw)


def record(folder):
    return json.loads((folder / "run.json").read_text())


# -- failures -------------------------------------------------------------------------------

def test_kinetic_energy_guard_stops_a_growing_instability(tmp_path):
    """The time step 10× nominal with a check every 10 steps: the kinetic energy grows by more than
    numerics.ke_jump within a chunk long before atoms are lost; the overlap guard is set wide
    open so that this guard, not that one, must catch it."""
    spec = tiny(numerics=Numerics(ke_jump=1.5, check_every=10, max_overlap=0.9))
    plan = build_plan(spec)
    plan.dt *= 10
    with pytest.raises(RunFailed):
        run_spec(spec, tmp_path, plan=plan, progress=False)
    rec = record(tmp_path)
    assert rec["status"] == "failed" and "kinetic energy jumped" in rec["reason"], rec["reason"]
    assert "numerics.ke_jump = 1.5" in rec["reason"]


@failure_mode('a run that blows up (time step far too large)',
              "run.json failed with the stage, the step and the guard ('Lost atoms' or 'largest overlap ...', 'time step'); the history up to the failure is kept")
def test_forced_blow_up_fails_with_reason_and_keeps_history(tmp_path):
    spec = tiny()
    plan = build_plan(spec)
    plan.dt *= 10  # 2× the refused limit of validation, which a plan built by hand bypasses
    with pytest.raises(RunFailed) as exc:
        run_spec(spec, tmp_path, plan=plan, progress=False)
    rec = record(tmp_path)
    assert rec["status"] == "failed" and folder_status(tmp_path) == "failed"
    assert rec["reason"] == str(exc.value)
    # whichever guard trips first (lost atoms or the overlap guard), the reason is explicit
    assert "stage 1 (compress) failed at step" in rec["reason"]
    assert "Lost atoms" in rec["reason"] or "largest overlap" in rec["reason"]
    assert "time step" in rec["reason"]
    assert rec["failed_stage"] == 1 and rec["failed_step"] > 0
    # the history up to the failure is on disk: every row fix print owed before the failing step
    h = read_history(tmp_path)
    assert h.step.iloc[-1] == HIST * (rec["failed_step"] // HIST) and len(h) == rec["failed_step"] // HIST + 1
    assert not RunLock(tmp_path).is_locked()


GUARDS = [
    (dict(numerics=Numerics(max_overlap=0.005)), "largest overlap is", "numerics.max_overlap = 0.005"),
    (dict(stages=(Compress(max_steps=3000),)), "did not reach its end criterion within its budget of 3000 steps",
     "stages[0].max_steps"),
]


@pytest.mark.parametrize("kw,what,key", GUARDS, ids=["overlap", "servo_budget"])
@failure_mode('a run-time guard trips (overlap above numerics.max_overlap, a servo out of its step budget)',
              "run.json failed naming the guard and its setting (e.g. 'numerics.max_overlap = 0.005', 'stages[0].max_steps'); history kept")
def test_guards_stop_the_stage_and_name_the_setting(tmp_path, kw, what, key):
    with pytest.raises(RunFailed):
        run_spec(tiny(**kw), tmp_path, progress=False)
    rec = record(tmp_path)
    assert rec["status"] == "failed" and what in rec["reason"] and key in rec["reason"], rec["reason"]
    assert len(read_history(tmp_path)) >= 1


def test_nan_state_stops_the_stage(tmp_path):
    """One particle's velocity set to NaN: the stage stops at the next output with a clear reason."""
    import numpy as np
    from lammps_triax.lammps.driver import LammpsSession
    plan = build_plan(tiny(stages=(Compress(),)))
    s = LammpsSession(plan, tmp_path)
    s.setup()
    s.execute("run 0")
    s.lmp.numpy.extract_atom("v")[0, 0] = np.nan
    with pytest.raises(RunFailed, match=r"stage 1 \(compress\) failed at step \d+: .*NaN: the state blew up"):
        s.run_stage(plan.stages[0])
    s.close()
    assert len(read_history(tmp_path)) >= 1


@failure_mode('SIGTERM (a batch system ending the job) during a run',
              "the run stops within a chunk; run.json failed 'terminated by SIGTERM'; `--resume` continues it")
def test_sigterm_marks_the_run_failed(tmp_path):
    prog = tmp_path / "t.toml"
    prog.write_text(textwrap.dedent("""
        name = "t"
        sample = { n = 150, mu_prep = 0.3 }
        output = { history_every = 200 }
        [[stages]]
        kind = "compress"
        [[stages]]
        kind = "drained"
        rate = 0.1
        eps_a_end = 0.1
    """))
    # a run of about a minute: SIGTERM arrives long before it could finish
    hist = tmp_path / "o" / "t" / "t" / "history.csv"
    proc = subprocess.Popen([sys.executable, "-m", "lammps_triax", "run", str(prog), "--out", str(tmp_path / "o"),
                             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while proc.poll() is None and (not hist.exists() or hist.read_text().count("\n") < 5):
        assert time.time() - t0 < 120
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode != 0
    rec = record(hist.parent)
    assert rec["status"] == "failed" and rec["reason"] == "terminated by SIGTERM", (rec["status"], rec["reason"], err)


# -- run folders ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """Two complete runs of the same spec and seed (one with dumps) and one with another seed."""
    base = tmp_path_factory.mktemp("done")
    spec = tiny("a")
    out = {"spec": spec, "a": base / "a", "b": base / "b", "c": base / "c"}
    run_spec(spec, out["a"], progress=False)
    run_spec(spec, out["b"], progress=False)
    run_spec(tiny("a", seed=2), out["c"], progress=False)
    return out


def test_same_program_seed_and_ranks_give_bitwise_identical_history(done):
    a, b, c = ((done[k] / "history.csv").read_bytes() for k in "abc")
    assert a == b
    assert a != c  # another seed, another packing: the comparison can fail
    for st_a, st_b in zip(record(done["a"])["stages"], record(done["b"])["stages"]):
        assert (done["a"] / st_a["restart"]).read_bytes() == (done["b"] / st_b["restart"]).read_bytes()


def test_run_json_records_versions_and_status(done):
    rec = record(done["a"])
    assert rec["status"] == "complete" and rec["reason"] is None and rec["mpi_ranks"] == 1
    v = rec["versions"]
    if subprocess.run(["git", "-C", os.path.dirname(__file__), "rev-parse", "HEAD"], capture_output=True).returncode == 0:
        assert len(v["lammps_triax_git"].split("-")[0]) == 40
    assert v["lammps_version"] >= 20250722 and "GRANULAR" in v["lammps_packages"]
    assert {"lammps", "numpy", "mpich"} <= set(v["packages"])
    assert rec["spec"]["sample"]["seed"] == 1 and rec["seed"] == 1


@failure_mode('`run` into a folder with a complete run (without --force), or `--resume` with another spec',
              '`... holds a complete run; use --force to overwrite or --resume to skip it` / `... another spec (changed: sample.mu_prep)`; nothing is touched')
def test_complete_run_is_not_overwritten_without_force(done):
    spec, a = done["spec"], done["a"]
    before = (a / "run.json").read_bytes(), (a / "history.csv").stat().st_mtime_ns
    with pytest.raises(RunFolderError, match="holds a complete run; use --force"):
        run_spec(spec, a, progress=False)
    assert run_spec(spec, a, resume=True, progress=False)["status"] == "complete"  # skipped, not rerun
    changed = spec.replace(sample=Sample(n=150, mu_prep=0.25))
    with pytest.raises(RunFolderError, match=r"another spec \(changed: sample.mu_prep\)"):
        run_spec(changed, a, resume=True, progress=False)
    assert ((a / "run.json").read_bytes(), (a / "history.csv").stat().st_mtime_ns) == before
    assert folder_status(a) == "complete"


@failure_mode('`run` into a folder with a failed run',
              "`... holds a failed run (reason); use --resume to continue it or --force to start again`; --force keeps files that are not the run's")
def test_failed_run_needs_resume_or_force_and_force_starts_again(tmp_path):
    spec = tiny(stages=(Compress(max_steps=2000),))
    with pytest.raises(RunFailed):
        run_spec(spec, tmp_path, progress=False)
    with pytest.raises(RunFolderError, match="holds a failed run .*--resume.*--force"):
        run_spec(tiny(), tmp_path, progress=False)
    with pytest.raises(RunFolderError, match="another spec"):
        run_spec(tiny(), tmp_path, resume=True, progress=False)
    (tmp_path / "notes.txt").write_text("mine")
    rec = run_spec(tiny(), tmp_path, force=True, progress=False)
    assert rec["status"] == "complete" and rec["resumes"] == []
    assert (tmp_path / "notes.txt").read_text() == "mine"  # only the run's own files are replaced
    assert read_history(tmp_path).stage.unique().tolist() == ["compress", "drained"]


def test_second_writer_is_refused_by_the_lock(tmp_path):
    with RunLock(tmp_path) as held:
        assert held.held and RunLock(tmp_path).is_locked()
        with pytest.raises(RunFolderError, match=f"in use by process {os.getpid()}"):
            run_spec(tiny(), tmp_path, progress=False)
        with pytest.raises(RunFolderError, match="in use"):
            RunLock(tmp_path).acquire()
    assert not RunLock(tmp_path).is_locked()
    assert not (tmp_path / "run.json").exists()


def test_lock_of_a_killed_process_is_free(tmp_path):
    code = f"from lammps_triax.runs.lock import RunLock; RunLock({str(tmp_path)!r}).acquire(); print('held', flush=True); import time; time.sleep(60)"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    assert RunLock(tmp_path).is_locked() and str(proc.pid) in RunLock(tmp_path).holder()
    proc.kill()
    proc.wait()
    assert not RunLock(tmp_path).is_locked()  # the kernel released it: no stale lock to clean up


def test_dumps_written_when_asked(tmp_path):
    rec = run_spec(tiny(output=Output(history_every=HIST, dump_every=2000)), tmp_path, progress=False)
    assert rec["status"] == "complete"
    for st in ("1_compress", "2_drained"):
        assert (tmp_path / f"dump.{st}.atoms.lammpstrj").stat().st_size > 0
        assert (tmp_path / f"dump.{st}.contacts").stat().st_size > 0


# -- atomic writes ----------------------------------------------------------------------------

def test_atomic_writes_keep_the_old_file_when_writing_fails(tmp_path):
    path = tmp_path / "run.json"
    atomic_write_json(path, {"status": "complete"})
    old = path.read_bytes()
    with pytest.raises(TypeError):
        atomic_write_json(path, {"status": "running", "bad": object()})
    with pytest.raises(RuntimeError):
        with atomic_output(tmp_path / "fig.png") as tmp:
            tmp.write_bytes(b"half a figure")
            raise RuntimeError("plotting failed")
    assert path.read_bytes() == old and not (tmp_path / "fig.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]  # no temporaries left
    with atomic_output(tmp_path / "fig.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path
        tmp.write_bytes(b"png")
    assert (tmp_path / "fig.png").read_bytes() == b"png"
    assert oct(path.stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m
