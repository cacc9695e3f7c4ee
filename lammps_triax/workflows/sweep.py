"""Run a list of specs, in parallel (``lammps_triax.workflows.executor``), and return their histories.

Each spec runs in its own folder ``OUT/<spec.name>-<key>``, ``key`` a hash of the spec, so a
folder holds exactly one spec and a complete run of the same spec is reused instead of run
again (sweeps that share runs, or a study run twice into the same folder, pay once).  Failed
runs are reported, not raised: a sweep goes on and the caller decides.

>>> res = run_specs([spec_a, spec_b], "runs/sweep", jobs=2)      # doctest: +SKIP
>>> res[0].history.head()                                         # doctest: +SKIP
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import time
import traceback
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import pandas as pd

from lammps_triax.model.specs import RunSpec
from lammps_triax.model.record import RunRecord, RunRecordError


def spec_key(spec: RunSpec) -> str:
    """First 12 hex digits of the SHA-1 of the spec as sorted JSON (same spec, same key)."""
    text = json.dumps(spec.to_dict(), sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def run_folder(spec: RunSpec, out) -> Path:
    return Path(out) / f"{spec.name}-{spec_key(spec)}"


@dataclass
class SweepResult:
    """One run of a sweep: ``status`` is ``complete``, ``reused`` (an earlier complete run) or ``failed``."""

    spec: RunSpec
    folder: Path
    status: str
    wall_s: float = 0.0
    error: str = ""
    _history: Optional[pd.DataFrame] = None

    @property
    def ok(self) -> bool:
        return self.status in ("complete", "reused")

    @property
    def history(self) -> Optional[pd.DataFrame]:
        """history.csv of the run (None if it failed)."""
        if self._history is None and self.ok:
            from lammps_triax.postprocess.history import read_history
            self._history = read_history(self.folder)
        return self._history


def _complete(spec: RunSpec, folder: Path) -> bool:
    rec = _record_of(spec, folder)
    return rec is not None and rec.get("status") == "complete" and (folder / "history.csv").exists()


def _sources(todo: dict, out: Path) -> dict:
    """{folder to do: a complete run in ``out`` that ends stage 1 as it would}: the same
    ``first_stage_key`` in run.json (``runs.reuse.first_stage_key``; e.g. runs that differ only
    in the shearing friction, which is set after the compression).  The run then starts from that
    run's stage-1 restart (``run_spec(first_stage_from=...)`` checks the match again, command for
    command), bit for bit the run it would have been."""
    from lammps_triax.lammps.plan import build_plan
    from lammps_triax.runs.reuse import first_stage_key
    have = {}
    for path in sorted(out.glob("*/run.json")):
        if path.parent in todo:
            continue
        try:
            rec = RunRecord.read(path)
        except (OSError, RunRecordError):
            continue
        if rec.get("status") == "complete" and rec.get("first_stage_key"):
            have.setdefault(rec.first_stage_key, path.parent)
    found = {}
    for folder, spec in (todo.items() if have else ()):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                key = first_stage_key(build_plan(spec))
        except Exception:  # noqa: BLE001 - no source: the run reports its own error
            continue
        if key in have:
            found[folder] = have[key]
    return found


#: how often a run waits for another process's run of the same spec in the same folder (s)
BUSY_POLL_S = 1.0
#: how long a run waits for that process at most (s; environment: LAMMPS_TRIAX_BUSY_WAIT_S):
#: far longer than a run of this package takes, yet a process that hangs holding the lock fails
#: this run (a SweepResult) instead of holding up the study for ever.  (The executor's
#: isolation.LOCK_WAIT_S, 300 s, is for an orphaned attempt that is already stopping.)
BUSY_WAIT_S = 6 * 3600.0
ENV_BUSY_WAIT = "LAMMPS_TRIAX_BUSY_WAIT_S"


def busy_wait_s() -> float:
    """The bound on the wait for a busy run folder: :data:`BUSY_WAIT_S` or $LAMMPS_TRIAX_BUSY_WAIT_S."""
    env = os.environ.get(ENV_BUSY_WAIT)
    if not env:
        return BUSY_WAIT_S
    try:
        v = float(env)
    except ValueError:
        v = float("nan")
    if not v >= 0 or math.isinf(v):
        raise ValueError(f"{ENV_BUSY_WAIT}={env!r} is not a time in seconds (a number >= 0)")
    return v


def _run_one(spec: RunSpec, folder: Path, source: Optional[Path] = None, resume: bool = True,
             busy_wait: Optional[float] = None) -> tuple[str, float, str]:
    """Run ``spec`` in ``folder``; with ``resume`` an unfinished run of the same spec there (a
    study stopped by Ctrl-C, a worker that died) is continued from its last completed stage,
    anything else in the folder starts again.  A folder that another process holds (another study
    computing the same run) is waited for, at most ``busy_wait`` s in all (None:
    :func:`busy_wait_s`), then reused or continued;
    after that bound the run fails, its reason naming the folder and the wait."""
    from lammps_triax.runs.lock import RunFolderBusy, RunLock
    from lammps_triax.runs.runner import run_spec
    t0 = time.perf_counter()
    limit = busy_wait_s() if busy_wait is None else busy_wait
    t_busy = None   # when the folder was first found busy: the bound is on the whole wait
    try:
        while True:
            rec = _record_of(spec, folder) if resume else None
            cont = rec is not None and (rec.get("status") != "complete" or (folder / "history.csv").exists())
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    rec = run_spec(spec, folder, force=not cont, resume=cont, progress=False, first_stage_from=source)
                return rec.get("status", "failed"), time.perf_counter() - t0, rec.get("reason") or ""
            except RunFolderBusy:
                # another study sharing this runs folder computes the same run now: wait for it
                # (the kernel frees the lock if that process dies), then reuse or continue it
                if not resume:
                    raise
                t_busy = time.monotonic() if t_busy is None else t_busy
                lock = RunLock(folder)
                while lock.is_locked():
                    waited = time.monotonic() - t_busy
                    if waited >= limit:
                        return ("failed", time.perf_counter() - t0,
                                f"{folder} stayed busy ({lock.holder() or 'another process'}) for {waited:.1f} s, "
                                f"the limit ({ENV_BUSY_WAIT}={limit:g} s): not run")
                    time.sleep(min(BUSY_POLL_S, max(limit - waited, 0.0)))
                if _complete(spec, folder):
                    return "reused", time.perf_counter() - t0, ""
    except Exception as exc:  # noqa: BLE001 - a sweep reports and goes on
        return "failed", time.perf_counter() - t0, f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"


def run_specs(specs: Sequence[RunSpec], out, jobs: int = 2, reuse: bool = True,
              scheduler: Optional[str] = None) -> list[SweepResult]:
    """Run every spec and return the results in order: through the executor of the study that
    runs now (``engine.executor.using``), else one of ``jobs`` workers (1: in this process) or
    the Dask ``scheduler``.

    Complete runs of the same spec found in ``out`` are reused and unfinished ones continued
    unless ``reuse`` is False, and a run whose first stage a complete run in ``out`` has
    computed starts after it (:func:`_sources`).  Two specs with the same name and content share
    one folder and run once.  A run that another process is computing in its folder is waited
    for, at most :func:`busy_wait_s`; past that it fails (its result says which folder, how long).
    """
    from lammps_triax.workflows.executor import Job, using
    busy_wait = busy_wait_s()   # (read here: a bad $LAMMPS_TRIAX_BUSY_WAIT_S is one error, not one per run)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    folders = [run_folder(s, out) for s in specs]
    results: dict[Path, SweepResult] = {}
    todo: dict[Path, RunSpec] = {}
    for spec, folder in zip(specs, folders):
        if folder in results or folder in todo:
            continue
        if reuse and _complete(spec, folder):
            results[folder] = SweepResult(spec, folder, "reused")
        else:
            todo[folder] = spec
    sources = _sources(todo, out) if todo and reuse else {}
    # resume as a keyword: a retried attempt's retry_kwargs set it again
    jobs_ = [Job(_run_one, (spec, folder, sources.get(folder)), {"resume": reuse, "busy_wait": busy_wait},
                 label=folder.name, folder=folder, retry_kwargs={"resume": True}) for folder, spec in todo.items()]
    with using(jobs if len(todo) > 1 else 1, scheduler) as ex:
        for job, o in zip(jobs_, ex.run(jobs_)):
            status, wall, err = o.value if o.ok else ("failed", 0.0, o.error)
            results[job.folder] = SweepResult(job.args[0], job.folder, status, wall, err)
    return [results[f] for f in folders]


def _record_of(spec: RunSpec, folder: Path) -> Optional[RunRecord]:
    """run.json of ``folder`` if it holds a run of exactly ``spec`` (any status)."""
    try:
        rec = RunRecord.from_directory(folder)
    except (OSError, RunRecordError):
        return None
    return rec if json.loads(json.dumps(spec.to_dict(), default=str)) == rec.get("spec") else None


def histories(specs: Sequence[RunSpec], out, jobs: int = 2, scheduler: Optional[str] = None) -> list[pd.DataFrame]:
    """The history DataFrames of :func:`run_specs`; raises RuntimeError naming the runs that failed."""
    res = run_specs(specs, out, jobs=jobs, scheduler=scheduler)
    bad = [r for r in res if not r.ok]
    if bad:
        raise RuntimeError("; ".join(f"{r.folder.name}: {r.error.splitlines()[0] if r.error else r.status}"
                                     for r in bad))
    return [r.history for r in res]
