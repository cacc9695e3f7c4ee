"""A job's own process (the isolation of :mod:`lammps_triax.workflows.executor`): the Dask task
(:func:`_remote`) runs its job in a process forked from a per-worker fork server, or in a fresh
interpreter (``python -m lammps_triax.workflows.isolation JOB RESULT``), and watches it."""
from __future__ import annotations

import contextlib
import json
import os
import pickle
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from lammps_triax.runs.lock import RunLock
from lammps_triax.runs.provenance import ENV_WORKER
from lammps_triax.model.record import RunRecord, RunRecordError

#: a job asked to stop ends its chunk first; after this long it is killed (its run then reads
#: as interrupted: still resumable)
STOP_GRACE_S = 120.0
#: a retried job waits this long for its orphaned first attempt to release the run folder
LOCK_WAIT_S = 300.0
POLL_S = 0.5


@dataclass(frozen=True)
class Job:
    """``fn(*args, **kwargs)`` in a fresh process; ``fn`` a module-level function (it is pickled).

    ``folder``: the run folder the job writes, if any.  A retried attempt (its worker died) that
    finds the folder's run.json written by an earlier attempt of the same task calls ``fn`` with
    ``retry_kwargs`` merged into ``kwargs`` (e.g. ``{"resume": True}``)."""

    fn: Callable
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)
    label: str = ""
    folder: Optional[Path] = None
    retry_kwargs: dict = field(default_factory=dict)



# -- on a worker ------------------------------------------------------------------------------

def _remote(job: Job, key: str, stop_name: str, topic: str) -> tuple:
    """The Dask task: the job in a fresh process, watched for the study's stop event."""
    from distributed import Event, get_worker
    worker = get_worker()
    stop = Event(stop_name)
    if stop.is_set():
        return False, None, "not started: the study was stopped"
    worker.log_event(topic, {"start": key})
    try:
        return isolated(job, key, {"worker": worker.address, "worker_name": str(worker.name)}, stop.wait)
    finally:
        worker.log_event(topic, {"end": key})


#: what the fork server imports once (lammps_triax.workflows._preload: the run path, numba's
#: kernel, the lammps module)
PRELOAD = ("lammps_triax.workflows._preload",)
_FORKSERVER: list = []


def _fork_context():
    """The multiprocessing fork-server context of this worker, or None where there is none."""
    if not _FORKSERVER:
        import multiprocessing
        ctx = None
        # a daemonic worker may not have children (dask's default; the embedded cluster's workers
        # are started non-daemonic, LocalWorkers): then a fresh interpreter per job
        if ("forkserver" in multiprocessing.get_all_start_methods() and not multiprocessing.current_process().daemon
                and not os.environ.get("LAMMPS_TRIAX_NO_FORKSERVER")):
            ctx = multiprocessing.get_context("forkserver")
            ctx.set_forkserver_preload(list(PRELOAD))
        _FORKSERVER.append(ctx)
    return _FORKSERVER[0]


class _Forked:
    """A job's process forked from the fork server, with Popen's poll/returncode/signals."""

    def __init__(self, ctx, inp: Path, out: Path, log: Path, worker: str):
        self.p = ctx.Process(target=_forked_main, args=(str(inp), str(out), str(log), worker), daemon=False)
        self.p.start()

    def poll(self):
        return self.p.exitcode

    @property
    def returncode(self):
        return self.p.exitcode

    def send_signal(self, sig):
        with contextlib.suppress(ProcessLookupError, TypeError):
            os.kill(self.p.pid, sig)

    def kill(self):
        self.send_signal(signal.SIGKILL)

    def wait(self, timeout=None):
        self.p.join(timeout)
        if self.p.exitcode is None:
            raise subprocess.TimeoutExpired("job", timeout)
        return self.p.exitcode


def probe() -> dict:
    """A job that imports what a run imports and reports its process's CPU seconds so far (the
    per-job start-up cost: ``analysis/executor_fork.py``) and whether it was forked."""
    import importlib
    for mod in PRELOAD:
        importlib.import_module(mod)
    return {"pid": os.getpid(), "cpu_s": time.process_time(), "env_worker": bool(os.environ.get(ENV_WORKER))}


def _forked_main(inp: str, out: str, log: str, worker: str) -> None:
    """The job's process (forked): its own session, output to the log, the worker's record."""
    os.setsid()
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    nul = os.open(os.devnull, os.O_RDONLY)
    os.dup2(nul, 0)
    os.close(nul)
    os.environ[ENV_WORKER] = worker
    sys.exit(_child(inp, out))


def isolated(job: Job, key: str, info: dict, should_stop: Callable[[float], bool] = lambda t: time.sleep(t)) -> tuple:
    """(ok, value, error) of ``job`` run in a process of its own (module docstring);
    ``should_stop(timeout)`` is polled while it runs (True: SIGTERM, the job ends its chunk;
    killed after STOP_GRACE_S)."""
    with tempfile.TemporaryDirectory(prefix="lammps_triax-job-") as tmp:
        inp, out, log = Path(tmp) / "job.pkl", Path(tmp) / "result.pkl", Path(tmp) / "output.txt"
        inp.write_bytes(pickle.dumps((job, key)))
        worker = json.dumps({**info, "task": key})
        ctx = _fork_context()
        if ctx is not None:
            log.touch()
            proc = _Forked(ctx, inp, out, log, worker)
        else:
            env = dict(os.environ, **{ENV_WORKER: worker})
            with open(log, "wb") as f:
                proc = subprocess.Popen([sys.executable, "-m", __name__, str(inp), str(out)], stdin=subprocess.DEVNULL,
                                        stdout=f, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        try:
            while proc.poll() is None:
                if should_stop(POLL_S):
                    _terminate(proc)
        except BaseException:   # the worker itself is going: its job ends its chunk first
            _terminate(proc)
            raise
        if out.exists():
            return pickle.loads(out.read_bytes())
        tail = log.read_text(errors="replace").strip()[-1500:]
        code = proc.returncode
        how = f"signal {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"
        return False, None, f"the job's process ended ({how}) without a result" + (f":\n{tail}" if tail else "")


def _terminate(proc) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


# -- in the job's own process -------------------------------------------------------------------

def _attempted(folder: Path, key: str) -> bool:
    """Whether an earlier attempt of task ``key`` wrote the run folder's record."""
    try:
        return (RunRecord.from_directory(folder).get("worker") or {}).get("task") == key
    except (OSError, RunRecordError, AttributeError):
        return False


def _watch_parent(poll: float = POLL_S) -> None:
    """SIGTERM to this process when its parent (the worker) dies: the run ends its chunk and
    records itself, and the folder is free for the retried task."""
    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(poll)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, daemon=True, name="watch-parent").start()


def _child(inp: str, out: str) -> int:
    from lammps_triax.io import atomic_write_bytes
    from lammps_triax.lammps.signals import Terminated

    def terminated(signum, frame):   # outside a run (whose runner defers it to the chunk's end)
        raise Terminated(128 + signum)

    signal.signal(signal.SIGTERM, terminated)
    _watch_parent()
    job, key = pickle.loads(Path(inp).read_bytes())
    kwargs = dict(job.kwargs)
    if job.folder is not None and _attempted(Path(job.folder), key):
        t0 = time.monotonic()
        while RunLock(Path(job.folder)).is_locked() and time.monotonic() - t0 < LOCK_WAIT_S:
            time.sleep(POLL_S)
        kwargs.update(job.retry_kwargs)
    try:
        res = (True, job.fn(*job.args, **kwargs), "")
    except BaseException as exc:  # noqa: BLE001 - reported to the client, never raised on the worker
        res = (False, None, f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}")
    try:
        data = pickle.dumps(res)
    except Exception as exc:  # noqa: BLE001
        data = pickle.dumps((False, None, f"the job's result cannot be sent back: {type(exc).__name__}: {exc}"))
    atomic_write_bytes(out, data)
    return 0


if __name__ == "__main__":
    sys.exit(_child(*sys.argv[1:3]))
