"""The one executor (lammps_triax.workflows.executor, Dask) against real processes: a `dask scheduler`
with two `dask worker` processes on 127.0.0.1, the embedded LocalCluster of `--jobs`, a worker
killed mid-run, Ctrl-C and SIGTERM of the client; and, where this machine runs Slurm, a
dask-jobqueue SLURMCluster and the exported decks' job array.

Every history is compared byte for byte with the same program run in this process, one run
after the other.  Every process a test starts is stopped at its end (bounded waits)."""
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest

from conftest import ROOT
from test_resume import PROGRAM as RESUME_PROGRAM

pytest.importorskip("distributed")

#: test_resume's program (150 spheres, a shear of 42,000 steps) as two runs, seeds 1 and 2
PROGRAM = RESUME_PROGRAM.replace('name = "kr"', 'name = "two"') + textwrap.dedent("""
    [[runs]]
    name = "a"
    [[runs]]
    name = "b"
    sample = { seed = 2 }
""")
RUNS = ("a", "b")
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
ENV.pop("LAMMPS_TRIAX_SCHEDULER", None)


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "lammps_triax", *map(str, args)]


def record(folder: Path) -> dict:
    return json.loads((folder / "run.json").read_text())


def shear_rows(folder: Path) -> int:
    """History rows of stage 3 (the shear) written so far."""
    try:
        text = (folder / "history.csv").read_text()
    except OSError:
        return 0
    return text.split("# stage 3:", 1)[1].count("\n") - 1 if "# stage 3:" in text else 0


def wait_for(cond, timeout: float, what: str, proc=None) -> None:
    t0 = time.monotonic()
    while not cond():
        if proc is not None and proc.poll() is not None:
            out = proc.communicate()[0] if proc.stdout else ""
            pytest.fail(f"{what}: the process ended first ({proc.returncode}): {str(out)[-2000:]}")
        if time.monotonic() - t0 > timeout:
            pytest.fail(f"{what}: not within {timeout} s")
        time.sleep(0.05)


def stop(procs, timeout: float = 20) -> None:
    """SIGTERM, then SIGKILL after ``timeout``: every process in ``procs`` (Popen or psutil)."""
    for p in procs:
        with _gone():
            p.terminate()
    for p in procs:
        with _gone():
            p.wait(timeout)
            continue
        with _gone():
            p.kill()
            p.wait(10)


class _gone:
    """Ignore a process that has already gone (or will not go: stop() kills it next)."""
    def __enter__(self):
        return self

    def __exit__(self, typ, exc, tb):
        return typ is not None and issubclass(typ, (ProcessLookupError, psutil.Error, subprocess.TimeoutExpired))


def alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    b = tmp_path_factory.mktemp("executor")
    (b / "two.toml").write_text(PROGRAM)
    return b


@pytest.fixture(scope="module")
def reference(base):
    """The program run here, run after run (no cluster): {run: history bytes}."""
    from lammps_triax.workflows.batch import run_program
    assert run_program(base / "two.toml", base / "ref", progress=False) == 0
    return {r: (base / "ref" / "two" / r / "history.csv").read_bytes() for r in RUNS}


@pytest.fixture(scope="module")
def dask_cluster(base):
    """`dask scheduler` and two `dask worker` processes (nanny each, one thread) on 127.0.0.1."""
    from distributed import Client
    folder = base / "dask"
    folder.mkdir()
    sched_file = folder / "scheduler.json"
    procs = []
    try:
        with open(folder / "scheduler.log", "w") as log:
            procs.append(subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port",
                                           "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
                                          stdout=log, stderr=subprocess.STDOUT, env=ENV))
        wait_for(sched_file.exists, 60, "the scheduler file")
        for i in (1, 2):
            with open(folder / f"worker{i}.log", "w") as log:
                procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", "--scheduler-file",
                                               str(sched_file), "--nworkers", "1", "--nthreads", "1", "--host",
                                               "127.0.0.1", "--no-dashboard", "--memory-limit", "0", "--name", f"w{i}"],
                                              stdout=log, stderr=subprocess.STDOUT, env=ENV))
        client = Client(scheduler_file=str(sched_file), timeout=30)
        client.wait_for_workers(2, timeout=60)
        yield client
        client.close()
    finally:
        stop(procs[1:])
        stop(procs[:1])


def test_scheduler_runs_the_program_as_here(base, reference, dask_cluster):
    """`run --scheduler ADDRESS`: the runs go to the two workers; the same histories as here, and
    run.json says which worker (and host, process) ran each."""
    addr = dask_cluster.scheduler.address
    workers = set(dask_cluster.scheduler_info()["workers"])
    out = base / "sched"
    res = subprocess.run(cli("run", base / "two.toml", "--out", out, "--scheduler", addr, "--quiet"),
                         capture_output=True, text=True, env=ENV, timeout=300)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert f"Dask scheduler {addr}" in res.stdout and "2 of 2 runs complete" in res.stdout
    for r in RUNS:
        assert (out / "two" / r / "history.csv").read_bytes() == reference[r], r
        w = record(out / "two" / r)["worker"]
        assert w["worker"] in workers and w["task"].startswith(f"{r}-") and w["pid"] != os.getpid()


def test_killed_worker_is_replaced_and_the_run_resumes(base, reference, dask_cluster):
    """SIGKILL of the worker process in the middle of the shear: the run's own process stops at
    the end of its chunk, the scheduler gives the task to another worker, which continues the run
    from its last completed stage; the history is the undisturbed one, byte for byte.  (The
    scheduler comes from the environment variable here.)"""
    addr = dask_cluster.scheduler.address
    out = base / "killed"
    run = out / "two" / "a"
    proc = subprocess.Popen(cli("run", base / "two.toml", "--out", out, "--only", "a", "--quiet"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=dict(ENV, LAMMPS_TRIAX_SCHEDULER=addr))
    try:
        wait_for(lambda: shear_rows(run) >= 10, 120, "the shear stage", proc)
        first = record(run)["worker"]
        pid = dask_cluster.run(os.getpid)[first["worker"]]
        os.kill(pid, signal.SIGKILL)
        output = proc.communicate(timeout=300)[0]
    finally:
        stop([proc])
    assert proc.returncode == 0, output[-3000:]
    rec = record(run)
    assert rec["status"] == "complete" and (run / "history.csv").read_bytes() == reference["a"]
    (resumed,) = rec["resumes"]
    assert resumed["from_stage"] == 3 and resumed["previous_worker"]["worker"] == first["worker"]
    assert resumed["previous_reason"] == "terminated by SIGTERM"     # it stopped itself when its worker died
    assert rec["worker"]["worker"] != first["worker"] and rec["worker"]["task"] == first["task"]
    assert not alive(first["pid"])


def _interrupt_both(cmd, out: Path, sig, group: bool, runs=RUNS):
    """Start ``cmd``, send ``sig`` once its ``runs`` (folders in ``out``) shear; returns (rc,
    output, wall to exit, run processes); fails unless every process the command started ends."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV,
                            start_new_session=True)
    kids = []
    try:
        wait_for(lambda: all(shear_rows(out / r) >= 2 for r in runs), 180, "the shear stages", proc)
        pids = [record(out / r)["worker"]["pid"] for r in runs]
        kids = psutil.Process(proc.pid).children(recursive=True)
        t0 = time.monotonic()
        os.killpg(proc.pid, sig) if group else proc.send_signal(sig)
        output = proc.communicate(timeout=120)[0]
        wall = time.monotonic() - t0
        wait_for(lambda: not any(alive(p) for p in pids) and not any(alive(k.pid) for k in kids), 30,
                 "every worker and run process to end")
    finally:
        stop([proc, *kids])
    return proc.returncode, output, wall, pids


def test_ctrl_c_of_run_jobs_stops_the_workers_and_leaves_the_runs_resumable(base, reference):
    """Ctrl-C (SIGINT to the terminal's process group) of `run --jobs 2`, the embedded
    LocalCluster: one line, no traceback; the workers and the runs' processes end within a chunk;
    both runs are failed with the reason and their completed stages; `--resume --jobs 2` then
    gives the undisturbed histories."""
    out = base / "ctrl_c"
    rc, output, wall, _ = _interrupt_both(cli("run", base / "two.toml", "--out", out, "--jobs", "2", "--quiet"),
                                          out / "two", signal.SIGINT, group=True)
    assert rc == 130 and "Traceback" not in output, output[-3000:]
    assert output.strip().splitlines()[-1] == "lammps-triax: interrupted; resume with --resume"
    assert "local Dask cluster of 2 worker processes" in output
    assert wall < 60
    for r in RUNS:
        rec = record(out / "two" / r)
        assert rec["status"] == "failed" and rec["reason"] == "terminated by SIGTERM"
        assert [s["label"] for s in rec["stages"]] == ["compress", "equilibrate"]
    res = subprocess.run(cli("run", base / "two.toml", "--out", out, "--jobs", "2", "--quiet", "--resume"),
                         capture_output=True, text=True, env=ENV, timeout=300)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    for r in RUNS:
        assert (out / "two" / r / "history.csv").read_bytes() == reference[r], r
        assert [x["from_stage"] for x in record(out / "two" / r)["resumes"]] == [3]


def test_ctrl_c_of_a_serial_run_stops_it_at_the_end_of_its_chunk(base, reference):
    """Without a cluster the run is in the command's process: Ctrl-C is deferred to the end of the
    chunk (a KeyboardInterrupt inside the kinematics callback would be swallowed by ctypes and the
    run would complete), the run is failed with the reason, one line; --resume completes it."""
    out = base / "serial_ctrl_c"
    rc, output, wall, _ = _interrupt_both(cli("run", base / "two.toml", "--out", out, "--only", "a", "--quiet"),
                                          out / "two", signal.SIGINT, group=True, runs=("a",))
    assert rc == 130 and output.strip() == "lammps-triax: interrupted; resume with --resume", output[-3000:]
    rec = record(out / "two" / "a")
    assert rec["status"] == "failed" and rec["reason"] == "interrupted (SIGINT / Ctrl-C)" and wall < 30
    res = subprocess.run(cli("run", base / "two.toml", "--out", out, "--only", "a", "--quiet", "--resume"),
                         capture_output=True, text=True, env=ENV, timeout=300)
    assert res.returncode == 0 and (out / "two" / "a" / "history.csv").read_bytes() == reference["a"], res.stderr


SWEEP = """
import sys
from lammps_triax.model.program import load_program
from lammps_triax.workflows.sweep import run_specs
specs = load_program(sys.argv[1]).runs
try:
    res = run_specs(specs, sys.argv[2], jobs=2)
except KeyboardInterrupt as exc:
    print("stopped:", type(exc).__name__)
    sys.exit(3)
print([r.status for r in res])
"""


def test_sigterm_of_a_sweep_stops_it_and_a_second_sweep_continues_the_runs(base, reference):
    """The diagnosis' path (sweep.run_specs on the embedded cluster): SIGTERM of the client stops
    both runs within a chunk (executor.Interrupted); the same sweep again continues them from
    their last completed stage and ends with the undisturbed histories."""
    from lammps_triax.model.program import load_program
    from lammps_triax.workflows.sweep import run_folder
    out = base / "sweep"
    specs = load_program(base / "two.toml").runs
    script = base / "sweep.py"
    script.write_text(SWEEP)
    folders = {s.name: run_folder(s, out) for s in specs}
    names = base / "sweep_by_name"   # the sweep's folders under the run names, for _interrupt_both
    names.mkdir()
    for r, f in folders.items():
        (names / r).symlink_to(f, target_is_directory=True)
    rc, output, wall, _ = _interrupt_both([sys.executable, str(script), base / "two.toml", out], names,
                                          signal.SIGTERM, group=False)
    assert rc == 3 and "stopped: Interrupted" in output, output[-3000:]
    assert wall < 60
    for f in folders.values():
        rec = record(f)
        assert rec["status"] == "failed" and rec["reason"] == "terminated by SIGTERM"
    res = subprocess.run([sys.executable, str(script), base / "two.toml", out], capture_output=True, text=True,
                         env=ENV, timeout=300)
    assert res.returncode == 0 and "['complete', 'complete']" in res.stdout, res.stdout[-2000:] + res.stderr[-2000:]
    for r, f in folders.items():
        assert (f / "history.csv").read_bytes() == reference[r], r
        assert [x["from_stage"] for x in record(f)["resumes"]] == [3]


def test_bad_jobs_and_unreachable_scheduler_are_one_line(base, capsys):
    from lammps_triax.cli import main
    assert main(["run", str(base / "two.toml"), "--out", str(base / "bad"), "--jobs", "0"]) == 2
    assert "--jobs 0: give at least 1" in capsys.readouterr().err
    spec = base / "cluster.toml"
    spec.write_text('kind = "nosuch"\njobs = 1\n')
    assert main(["run", str(base / "two.toml"), "--out", str(base / "bad"), "--scheduler", str(spec)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lammps-triax: error: cluster spec") and err.count("\n") == 1, err
    assert not (base / "bad" / "two" / "a").exists()


# -- Slurm (only where this machine runs a Slurm cluster; CI does not need one) ---------------------

def _slurm_up() -> bool:
    if not shutil.which("sinfo") or not shutil.which("sbatch"):
        return False
    try:
        res = subprocess.run(["sinfo", "-h", "-o", "%a %t"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return res.returncode == 0 and any(line.startswith("up ") and line.split()[1] in ("idle", "mix")
                                       for line in res.stdout.splitlines())


slurm = pytest.mark.skipif(not _slurm_up(), reason="no Slurm cluster on this machine (sinfo)")


@slurm
def test_slurm_cluster_study_and_the_decks_job_array(base, reference):
    """A dask-jobqueue SLURMCluster (two batch jobs, one worker each) runs the program: the
    histories are the local ones.  The program's exported decks, submitted as the job array of
    their jobs.txt, finish and collect into complete run folders with the driver's numbers."""
    pytest.importorskip("dask_jobqueue")
    import pandas as pd
    from lammps_triax.runs.export import collect, export_program
    spec = base / "slurm_cluster.toml"
    spec.write_text(textwrap.dedent(f"""
        kind = "slurm"
        jobs = 2
        [options]
        cores = 1
        memory = "1GB"
        walltime = "00:10:00"
        log_directory = "{base / 'slurm_logs'}"
        job_script_prologue = ["export PYTHONPATH={ENV['PYTHONPATH']}"]
    """))
    out = base / "slurm"
    res = subprocess.run(cli("run", base / "two.toml", "--out", out, "--scheduler", spec, "--quiet"),
                         capture_output=True, text=True, env=ENV, timeout=400)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert "dask-jobqueue cluster" in res.stdout
    for r in RUNS:
        assert (out / "two" / r / "history.csv").read_bytes() == reference[r], r
    decks = base / "decks"
    export_program(base / "two.toml", decks)
    script = decks / "two" / "submit_slurm.sh"
    sub = subprocess.run(["sbatch", "--wait", "--ntasks=1", f"--output={decks / 'two' / 'slurm-%a.out'}", str(script)],
                         capture_output=True, text=True, env=ENV, timeout=400, cwd=decks / "two")
    assert sub.returncode == 0, sub.stdout + sub.stderr
    for path in collect(decks / "two"):
        rec = json.loads(path.read_text())
        assert rec["status"] == "complete", rec.get("reason")
        a = pd.read_csv(path.parent / "history.csv", comment="#")
        b = pd.read_csv(base / "ref" / "two" / path.parent.name / "history.csv", comment="#")
        num = a.select_dtypes("number").columns
        assert a.shape == b.shape and float((a[num] - b[num]).abs().max().max()) == 0.0
