"""Running a spec in a run folder (:func:`run_spec`) and resuming it.

A run folder holds ``run.json`` (spec, versions, numerics, status, stage summaries),
``history.csv`` (one row per output interval, stages separated by ``#`` comment lines),
``input.lmp`` (everything LAMMPS executed), ``cloud.data`` (the initial cloud),
``log.lammps``, one restart file per completed stage and the dumps.

``run.json`` is the commit record: it is written atomically, and a stage counts as done
only once it is listed there with ``complete: true`` (after its restart file was written).
Its ``status`` is ``running`` / ``complete`` / ``failed`` (with ``reason``); a run killed
with SIGKILL stays ``running`` with no process holding the lock, which
:func:`lammps_triax.model.record.folder_status` reports as ``interrupted``.

Rules:

* a second process writing into the same folder is refused (``.lock``, an ``flock`` that
  the kernel releases when its process dies, even by ``kill -9``);
* a complete run is never overwritten without ``force``; neither is a failed or
  interrupted one unless ``resume`` or ``force`` is given;
* ``resume`` skips a complete run, and continues a failed or interrupted run of the *same*
  spec from its last completed stage: it truncates ``history.csv`` to what the completed
  stages wrote, reads their last restart (``setup.lmp.j2`` re-issues every ``pair_coeff``,
  whose neighbour cutoff ``read_restart`` loses) and redoes the interrupted stage; a
  different spec is refused (``force`` starts again).

The pieces live beside this module: the lock (:mod:`.lock`), the record (:mod:`.record`),
the folder's files and rules (:mod:`.folder`), provenance (:mod:`.provenance`), the keys that
say "the same run" and the reuse of stage 1 or of a whole run (:mod:`.reuse`), the plan and
summary sections of the record (:mod:`.summary`) and the progress bar (:mod:`.progress`).
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import time
from pathlib import Path
from typing import Optional

from lammps_triax.io import atomic_write_bytes
from lammps_triax.lammps.driver import LammpsSession, RunFailed
from lammps_triax.lammps.mpi import mpi_rank_size
from lammps_triax.lammps.plan import RunPlan, build_plan, write_cloud_data
from lammps_triax.lammps.signals import Terminated, sigterm_deferred  # Terminated: part of this module's API
from lammps_triax.model.specs import RunSpec
from lammps_triax.runs.folder import appended_sizes, drop_replaced, history_digest, set_aside, start_point, truncate_history
from lammps_triax.runs.lock import RunLock
from lammps_triax.runs.progress import ProgressBar
from lammps_triax.runs.provenance import versions, worker_record
from lammps_triax.model.record import RunRecord, read_record, record_path
from lammps_triax.runs.reuse import first_stage_key, first_stage_source, start_from_source
from lammps_triax.runs.summary import friction_after, plan_record, summarise


def _reason(exc: BaseException) -> str:
    if isinstance(exc, RunFailed):
        return str(exc)
    if isinstance(exc, Terminated):
        return "terminated by SIGTERM"
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (SIGINT / Ctrl-C)"
    return f"{type(exc).__name__}: {exc}"


def run_spec(spec: RunSpec, folder, force: bool = False, resume: bool = False, progress: bool = True,
             plan: Optional[RunPlan] = None, first_stage_from=None) -> dict:
    """Run one spec in ``folder``; returns the run record (run.json's object, :meth:`RunRecord.to_dict`).

    Raises RunFolderError when the folder may not be used as asked, and RunFailed (after
    recording status 'failed' with the reason and keeping every file) when a stage fails.
    ``plan`` overrides the plan built from ``spec`` (tests use it to bypass validation).
    ``first_stage_from``: a run folder (the density calibration's compression) whose first stage
    is this run's (:func:`first_stage_source`): a new run starts after it from its restart
    instead of computing it again; run.json's ``first_stage_from`` says so (its ``folder``
    relative to ``folder``'s parent, :func:`~lammps_triax.model.record.record_path`).  Otherwise ignored.

    Under MPI every rank calls this; rank 0 locks the folder and writes the records.
    """
    folder = Path(folder)
    rank, nranks = mpi_rank_size()
    plan = plan or build_plan(spec)
    lock = RunLock(folder) if rank == 0 else None
    with (lock or contextlib.nullcontext()), sigterm_deferred():
        previous = read_record(folder)
        start_stage, done_stages = start_point(folder, spec, previous, force, resume)
        if start_stage is None:
            return previous.to_dict()
        folder.mkdir(parents=True, exist_ok=True)
        now = _dt.datetime.now().isoformat(timespec="seconds")
        source, why_not = None, "the run continues an earlier attempt"
        if start_stage == 1 and first_stage_from is not None:
            source, why_not = first_stage_source(plan, first_stage_from)
        if start_stage == 1:
            if rank == 0:   # a forced rerun keeps a complete run (or foreign data) aside until it completes
                set_aside(folder, previous, force)
            record = RunRecord(name=spec.name, status="running", reason=None, started=now,
                               spec=spec.to_dict(), seed=spec.sample.seed, plan=plan_record(plan),
                               first_stage_key=first_stage_key(plan),
                               mpi_ranks=nranks, stages=[], resumes=[])
        else:
            record = previous.replace(status="running", reason=None, stages=done_stages,
                                      resumes=list(previous.get("resumes", [])))
            record.resumes.append({"at": now, "from_stage": start_stage, "mpi_ranks": nranks,
                                                     "previous_status": previous.get("status"),
                                                     "previous_reason": previous.get("reason"),
                                                     "previous_worker": previous.get("worker")})
            if rank == 0:
                _prepare_resume(folder, plan, start_stage, done_stages[-1])
        if source is not None:   # stage 1 is another run's (a calibration's compression, a sweep's run): start after it
            if rank == 0:
                write_cloud_data(folder / "cloud.data", plan)
                record.stage1_sizes = start_from_source(folder, plan, Path(first_stage_from))
            record.first_stage_from = {"folder": record_path(first_stage_from, folder), "used": True,
                                       "wall_s": source.get("wall_s")}
            start_stage, done_stages = 2, [source]
            record.stages = list(done_stages)
        elif first_stage_from is not None:
            record.first_stage_from = {"folder": record_path(first_stage_from, folder), "used": False, "why": why_not}
        record.unset("summary", "failed_stage", "failed_step", "finished")  # of the interrupted attempt
        write = (lambda: record.write(folder)) if rank == 0 else (lambda: None)
        t0 = time.perf_counter()
        session = LammpsSession(plan, folder, log_append=start_stage > 1)
        record.versions = versions(session.lmp)
        record.worker = worker_record()
        bar = ProgressBar(plan, enabled=progress and rank == 0)
        try:
            if start_stage == 1:
                session.setup()
            else:
                # (input.lmp names the source as run.json does: no machine path)
                what = f"stage 1 from {record_path(first_stage_from, folder)}" if source is not None else "resumed"
                continue_from_restart(session, done_stages[-1]["restart"], start_stage - 1,
                                      note=f"{what}: stage {start_stage} ({now})")
            # first write only now: read_data/read_restart are collective, so under MPI every rank
            # has read the old run.json (and taken the same decision) before rank 0 replaces it
            write()
            for stage in plan.stages[start_stage - 1:]:
                res = session.run_stage(stage, progress=bar.update)
                bar.close_stage()
                record.stages.append({"index": res.index, "label": res.label, "kind": stage.kind,
                                         "steps": res.steps, "end_step": session.step(), "wall_s": res.wall_s,
                                         "complete": True, "restart": f"stage{stage.index}_{stage.label}.restart",
                                         **res.state, **(history_digest(folder) if rank == 0 else {})})
                if stage.index == 1 and rank == 0:   # what a run that starts from this one copies
                    session.lmp.flush_buffers()   # (LAMMPS' log)
                    record.stage1_sizes = appended_sizes(folder)
                write()
            record.status = "complete"
        except BaseException as exc:
            record.status = "failed"
            record.reason = _reason(exc)
            if isinstance(exc, RunFailed):
                record.failed_stage = exc.stage.index if exc.stage is not None else None
                record.failed_step = exc.step
            raise
        finally:
            bar.close_stage()
            record.wall_s = time.perf_counter() - t0
            record.finished = _dt.datetime.now().isoformat(timespec="seconds")
            write()
            session.close()
        if rank == 0:
            try:
                record.summary = summarise(folder, record.to_dict())
            except Exception as exc:  # noqa: BLE001 - a summary must not turn a complete run into a failure
                record.summary = {"error": f"{type(exc).__name__}: {exc}"}
            write()
            drop_replaced(folder)   # the new run is complete: the one it replaced may go
        return record.to_dict()


def _prepare_resume(folder: Path, plan: RunPlan, start_stage: int, last_done: dict) -> None:
    """Drop what the interrupted stage (and any later one) left behind: history.csv back to the
    bytes it held at the end of the last completed stage (by its title line and step for runs
    recorded without them)."""
    path = folder / "history.csv"
    if "history_bytes" in last_done:
        with open(path, "rb") as f:
            atomic_write_bytes(path, f.read(last_done["history_bytes"]))
    else:
        truncate_history(path, start_stage, int(last_done["end_step"]))
    for st in plan.stages[start_stage - 1:]:
        (folder / f"stage{st.index}_{st.label}.restart").unlink(missing_ok=True)
        for p in folder.glob(f"dump.{st.index}_{st.label}.*"):
            p.unlink()


def continue_from_restart(session: LammpsSession, restart: str, after_stage: int, note: str = "") -> None:
    """Put a fresh session into the state saved after stage ``after_stage`` (1-based) in ``restart``.

    ``setup.lmp.j2`` with ``ctx.restart_file`` reads the restart (atoms, velocities, contact
    history) and re-issues every ``pair_coeff``, with the friction in force after that stage:
    this LAMMPS build restores ``pair granular`` with a zero neighbour cutoff, and contacts would
    silently vanish (tests/test_restart_history.py pins both the trap and the cure).
    """
    from lammps_triax.lammps.render import render_setup
    session.ctx["restart_file"] = restart
    session.ctx["friction_prep"] = friction_after(session.plan, after_stage)
    head = f"# ---- {note or 'continue'}: from {restart} ----\n"
    # 'run 0' initialises the computes, as the completed stages' runs had in the uninterrupted
    # run: a stage that opens with $(v_p) (undrained, cyclic) fails otherwise ("compute cannot
    # be invoked before initialization by a run"); it changes no state (tests/test_resume.py)
    prime = "# initialise computes before the next stage evaluates them\nrun 0 post no\n"
    try:
        session.execute(head + render_setup(session.plan, session.ctx) + prime)
    except Exception as exc:  # noqa: BLE001 - a broken or foreign restart file
        raise RunFailed(None, f"cannot continue from {restart}: {str(exc).strip()}") from None
