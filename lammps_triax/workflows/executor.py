"""The one executor of every many-run path (``run --jobs``, sweeps, density calibrations,
``diagnose``, ``limits``, the bench): Dask distributed.

Where the jobs run (:class:`Executor`):

* ``jobs`` 1 and no scheduler: here, one after the other (a plain ``lammps-triax run``; under
  ``mpirun`` every rank runs them);
* ``jobs`` N > 1: an embedded cluster (:class:`LocalWorkers`) of N worker processes, one thread
  each, on 127.0.0.1;
* ``scheduler="tcp://HOST:PORT"`` (``--scheduler``, or the environment variable
  ``LAMMPS_TRIAX_SCHEDULER``): a running Dask scheduler and its workers, which must see the run
  folders under the same path (a shared file system);
* ``scheduler="cluster.toml"``: a dask-jobqueue cluster (Slurm, PBS, ...) from a cluster spec
  (:func:`jobqueue_cluster`; ``pip install .[cluster]``).

Isolation: a Dask task does not run its job itself; it starts a fresh process for it and waits,
so a LAMMPS crash, a numba or MPI state ends that process only: the worker goes on and the job is
reported failed.  The process is forked from a per-worker fork server that has imported the
package, numba's compiled kernel and the ``lammps`` module once (:data:`.isolation.PRELOAD`; no LAMMPS
instance, so no MPI state, exists before the fork): a fresh ``python -m
lammps_triax.workflows.isolation JOB RESULT`` spent 0.65–0.7 s of CPU per job on imports, the
fork about 0.07 s (``analysis/results/executor_fork/``).  Where the platform has no fork
server the fresh interpreter is used.

Faults: a worker that dies (SIGKILL, a lost node) loses no run.  Its job's process sees its parent
gone and stops at the end of its chunk (SIGTERM to itself: the runner records ``failed``,
"terminated by SIGTERM"), and the scheduler gives the task to another worker.  That attempt finds
its own run folder (run.json ``worker.task`` is the task's key), waits until the first attempt has
let go of the folder's lock and continues the run from its last completed stage (the job's
``retry_kwargs``: ``resume``), bit for bit the run an undisturbed worker computes.

Stop: SIGINT (Ctrl-C) or SIGTERM of the client sets a Dask ``Event`` that every task watches;
each sends SIGTERM to its job's process, which ends its chunk (``numerics.check_every`` steps)
and records its run ``failed`` with the reason, resumable with ``--resume``.  Jobs that have not
started are cancelled.  The local worker processes and the jobs' processes run in their own
sessions (the terminal's SIGINT does not reach them), so only this path stops them.

Progress: one display per executor (a whole study, however many batches it submits): jobs done,
running and failed, with an ETA; the scheduler and dashboard addresses are printed when a cluster
starts.  Each job's process gets ``LAMMPS_TRIAX_WORKER`` (the worker's address and name, the task
key), which :func:`lammps_triax.runs.runner.run_spec` records in run.json (``worker``).
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from lammps_triax.model.validation import SpecError
from lammps_triax.workflows.isolation import POLL_S, STOP_GRACE_S, Job, _remote

ENV_SCHEDULER = "LAMMPS_TRIAX_SCHEDULER"


class SchedulerError(SpecError):
    """The scheduler or cluster spec given cannot be used (before any run starts)."""


class JobFailed(RuntimeError):
    """A job that the rest of a study needs failed (:meth:`Executor.run_all`)."""


class Interrupted(KeyboardInterrupt):
    """SIGTERM of the client: handled as Ctrl-C (the study stops, its runs stay resumable)."""


@dataclass
class Outcome:
    """What a job gave: ``value`` (fn's return value) if ``ok``, else ``error`` (one line first)."""

    job: Job
    ok: bool
    value: Any = None
    error: str = ""


_ACTIVE: list["Executor"] = []


@contextlib.contextmanager
def using(jobs: int = 1, scheduler: Optional[str] = None, **kw):
    """The executor of the study now running (an enclosing :func:`using` or ``with Executor``),
    else a new one for the block: a diagnosis opens one, and every sweep inside shares its cluster."""
    if _ACTIVE:
        yield _ACTIVE[-1]
        return
    with Executor(jobs, scheduler, **kw) as ex:
        yield ex


def add_scheduler_option(parser) -> None:
    """``--scheduler``: where a many-run command sends its runs (lammps_triax.workflows.executor)."""
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="a running Dask scheduler (tcp://HOST:PORT; its workers must see --out under the same "
                             "path) or a dask-jobqueue cluster spec (FILE.toml); default: $LAMMPS_TRIAX_SCHEDULER, "
                             "else --jobs local workers")


def check_jobs(jobs) -> int:
    """``--jobs`` as an int ≥ 1, or a SpecError."""
    if not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 1:
        raise SpecError(f"--jobs {jobs!r}: give at least 1 (a whole number of parallel runs)")
    return jobs


class Executor:
    """Runs lists of :class:`Job` (module docstring); a context manager (the cluster starts at the
    first :meth:`run` that has jobs and closes with the block)."""

    def __init__(self, jobs: int = 1, scheduler: Optional[str] = None, say: Callable = print,
                 progress: bool = True, local: bool = False):
        self.jobs = check_jobs(jobs)
        env = os.environ.get(ENV_SCHEDULER) or None
        self.scheduler = scheduler if scheduler is not None else env
        self.local = local or self.scheduler == "local"   # the embedded cluster even for one worker (the bench)
        self.say = say
        self.progress = progress
        self.client = None
        self.cluster = None
        self.token = uuid.uuid4().hex[:12]
        self.topic = f"lammps_triax-{self.token}"
        self._started: set = set()
        self._ended: set = set()
        self._lock = threading.Lock()
        self._bar = None
        self.counts = {"done": 0, "failed": 0}

    @property
    def inline(self) -> bool:
        return self.jobs <= 1 and not self.scheduler and not self.local

    # -- lifetime ------------------------------------------------------------------------
    def __enter__(self):
        _ACTIVE.append(self)
        return self

    def __exit__(self, *exc):
        _ACTIVE.remove(self)
        self.close()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        with contextlib.suppress(Exception):
            if self.client is not None:
                self.client.close(timeout=10)
        with contextlib.suppress(Exception):
            if self.cluster is not None:
                self.cluster.close(timeout=30)   # (LocalWorkers or a dask-jobqueue cluster)
        self.client = self.cluster = None

    def _start(self) -> None:
        from distributed import Client
        target = self.scheduler
        if target in (None, "local"):
            self.cluster = LocalWorkers(self.jobs)
            what = f"local Dask cluster of {self.jobs} worker processes"
        elif Path(target).suffix == ".toml":
            self.cluster = jobqueue_cluster(Path(target))
            what = f"dask-jobqueue cluster from {target}"
        else:
            what = f"Dask scheduler {target}"
        try:
            if isinstance(self.cluster, LocalWorkers):
                self.client = Client(self.cluster.scheduler, timeout="30s")
                self.client.wait_for_workers(self.jobs, timeout=120)
            else:
                self.client = Client(self.cluster if self.cluster is not None else target, timeout="30s")
        except (OSError, TimeoutError, ValueError) as exc:
            tail = self.cluster.log_tail() if isinstance(self.cluster, LocalWorkers) else ""
            self.close()
            raise SchedulerError(f"cannot reach the {what}: {exc}" + (f"\n{tail}" if tail else "")) from None
        self.client.subscribe_topic(self.topic, self._event)
        dash = self.client.dashboard_link if _has_bokeh() else "none (pip install bokeh)"
        self._say(f"{what}: scheduler {self.client.scheduler.address}, dashboard {dash}")

    def _event(self, event) -> None:
        """A task's start or end (``Worker.log_event``; called on the client's event loop)."""
        msg = event[1]
        with self._lock:
            (self._started if "start" in msg else self._ended).add(msg.get("start") or msg.get("end"))

    # -- running ----------------------------------------------------------------------------
    def run(self, jobs: Sequence[Job], on_done: Optional[Callable[[Outcome], None]] = None,
            desc: str = "runs") -> list[Outcome]:
        """Every job (in parallel where the executor has workers); the outcomes in job order.
        ``on_done`` is called with each outcome as it arrives.  SIGINT or SIGTERM stops the
        jobs (module docstring) and raises KeyboardInterrupt."""
        jobs = list(jobs)
        if not jobs:
            return []
        on_done = on_done or (lambda o: None)
        if self.inline:
            outs = []
            for job in jobs:
                outs.append(_inline(job))
                on_done(outs[-1])
            return outs
        if self.client is None:
            self._start()
        bar = self._progress(len(jobs), desc)
        keys = [f"{_safe(job.label) or 'job'}-{uuid.uuid4().hex[:10]}" for job in jobs]
        stop = f"{self.topic}-stop"
        with _sigterm_raises():
            # in the order given (a scheduler would otherwise start independent tasks in any order)
            futs = [self.client.submit(_remote, job, key, stop, self.topic, key=key, pure=False, priority=len(jobs) - i)
                    for i, (job, key) in enumerate(zip(jobs, keys))]
            outs: list = [None] * len(jobs)
            pending = dict(enumerate(futs))
            try:
                while pending:
                    for i in [i for i, f in pending.items() if f.done()]:
                        outs[i] = _outcome(jobs[i], pending.pop(i))
                        self.counts["done" if outs[i].ok else "failed"] += 1
                        on_done(outs[i])
                        if bar is not None:
                            bar.update()
                    self._show(bar, keys)
                    if pending:
                        time.sleep(POLL_S / 2)
            except BaseException:
                self._stop(stop, list(pending.values()))
                raise
        return outs

    def run_all(self, jobs: Sequence[Job], what: str, desc: str = "runs") -> list:
        """The jobs' values, in order; JobFailed naming the first job that failed."""
        outs = self.run(jobs, desc=desc)
        for o in outs:
            if not o.ok:
                raise JobFailed(f"{o.job.label}: {what} failed: {o.error.splitlines()[0] if o.error else 'no reason'}")
        return [o.value for o in outs]

    def _stop(self, stop: str, pending: list) -> None:
        """Ask every running job to end its chunk and record its run; cancel the others."""
        from distributed import Event
        with contextlib.suppress(BaseException):
            Event(stop, client=self.client).set()
        with self._lock:
            running = [f for f in pending if f.key in self._started and f.key not in self._ended]
        with contextlib.suppress(BaseException):
            self.client.cancel([f for f in pending if f not in running])
        deadline = time.monotonic() + STOP_GRACE_S + 10
        try:
            while any(not f.done() for f in running) and time.monotonic() < deadline:
                time.sleep(0.2)
        except KeyboardInterrupt:   # a second Ctrl-C: stop waiting (closing the cluster stops them too)
            pass
        with contextlib.suppress(BaseException):
            self.client.cancel(running)

    def _progress(self, n: int, desc: str):
        if not self.progress:
            return None
        if self._bar is None:
            from tqdm.auto import tqdm
            self._bar = tqdm(total=n, desc=desc, unit="job", disable=None, dynamic_ncols=True)
        else:   # one display for the whole study: a later batch adds to its total
            self._bar.total += n
            self._bar.refresh()
        return self._bar

    def _show(self, bar, keys) -> None:
        if bar is None:
            return
        with self._lock:
            running = sum(k in self._started and k not in self._ended for k in keys)
        bar.set_postfix_str(f"running {running}, failed {self.counts['failed']}", refresh=False)

    def write(self, line: str) -> None:
        """A line above the progress display (or plain, without one)."""
        if self._bar is not None and not self._bar.disable:
            self._bar.write(line)
        else:
            self._say(line)

    def _say(self, line: str) -> None:
        self.say(line)
        sys.stdout.flush()


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "._" else "_" for c in str(label))[:60]


def _inline(job: Job) -> Outcome:
    try:
        return Outcome(job, True, job.fn(*job.args, **job.kwargs))
    except Exception as exc:  # noqa: BLE001 - a failed job is an outcome, as on a worker
        return Outcome(job, False, error=f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}")


def _outcome(job: Job, fut) -> Outcome:
    if fut.status == "cancelled":
        return Outcome(job, False, error="cancelled")
    try:
        ok, value, error = fut.result()
    except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the task's workers kept dying
        return Outcome(job, False, error=f"{type(exc).__name__}: {exc}")
    return Outcome(job, ok, value, error)


@contextlib.contextmanager
def _sigterm_raises():
    """While the client waits: SIGTERM raises :class:`Interrupted` (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Interrupted()

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def _sigint_ignored():
    """Processes started in the block inherit SIGINT ignored (a started Python keeps it so): the
    terminal's Ctrl-C reaches the client only, which stops the jobs in order."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _has_bokeh() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


class LocalWorkers:
    """The embedded cluster: a scheduler in this process and ``n`` ``dask worker`` processes (a
    nanny and one single-threaded worker each) on 127.0.0.1.

    The workers are started as commands, not forked or spawned from this process, so a script
    without a ``__main__`` guard works; they run in their own sessions (the terminal's Ctrl-C
    reaches this process only, which stops the jobs in order) and end by themselves 60 s after
    losing the scheduler (this process killed outright)."""

    def __init__(self, n: int):
        from distributed import LocalCluster
        self._tmp = tempfile.TemporaryDirectory(prefix="lammps_triax-workers-")
        self.log = Path(self._tmp.name) / "workers.log"
        self.scheduler = LocalCluster(n_workers=0, host="127.0.0.1", scheduler_port=0,
                                      dashboard_address=":0" if _has_bokeh() else None)
        cmd = [sys.executable, "-m", "dask", "worker", self.scheduler.scheduler_address, "--nworkers", "1",
               "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard", "--death-timeout", "60",
               # no memory limit: the runs live in the jobs' processes, not in the worker (whose
               # monitor would otherwise restart it at a fraction of the machine's memory)
               "--memory-limit", "0"]
        # non-daemonic worker processes: they may fork their jobs from a fork server (isolated)
        env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
        with open(self.log, "ab") as log:
            self.procs = [subprocess.Popen(cmd + ["--name", f"local-{i}"], stdin=subprocess.DEVNULL, stdout=log,
                                           stderr=subprocess.STDOUT, start_new_session=True, env=env)
                          for i in range(n)]

    def log_tail(self) -> str:
        with contextlib.suppress(OSError):
            return self.log.read_text(errors="replace")[-1500:]
        return ""

    def close(self, timeout: float = 30) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()   # the worker closes its nanny and its worker process
        t0 = time.monotonic()
        for p in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(max(timeout - (time.monotonic() - t0), 0.1))
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        self.scheduler.close()
        self._tmp.cleanup()


def jobqueue_cluster(path: Path):
    """A dask-jobqueue cluster from a cluster spec (TOML)::

        kind = "slurm"          # slurm, pbs, sge, lsf, oar, htcondor, moab: dask_jobqueue.<Kind>Cluster
        jobs = 4                # batch jobs to start, one Dask worker (one core) each
        [options]               # keyword arguments of the cluster class
        cores = 1
        memory = "2GB"
        walltime = "02:00:00"
        queue = "debug"
        job_script_prologue = ["source ~/venv/bin/activate"]

    Each worker runs one job at a time (``cores`` = ``processes`` = 1 unless given)."""
    from lammps_triax.model.program import tomllib
    try:
        spec = tomllib.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise SchedulerError(f"cluster spec {path}: {exc}") from None
    try:
        import dask_jobqueue
    except ImportError:
        raise SchedulerError(f"cluster spec {path}: needs dask-jobqueue (pip install .[cluster])") from None
    kind = str(spec.get("kind", "slurm")).lower()
    names = {k.lower().removesuffix("cluster"): k for k in dir(dask_jobqueue) if k.endswith("Cluster")}
    if kind not in names or kind == "job":
        raise SchedulerError(f"cluster spec {path}: kind = {kind!r}; allowed: {', '.join(sorted(set(names) - {'job'}))}")
    unknown = set(spec) - {"kind", "jobs", "options"}
    if unknown:
        raise SchedulerError(f"cluster spec {path}: unknown keys {sorted(unknown)}; allowed: kind, jobs, [options]")
    opts = {"cores": 1, "processes": 1, "memory": "2GB", **dict(spec.get("options", {}))}
    with _sigint_ignored():
        cluster = getattr(dask_jobqueue, names[kind])(**opts)
    cluster.scale(jobs=int(spec.get("jobs", 1)))
    return cluster


