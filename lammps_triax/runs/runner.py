"""Run folders: one run of a spec, its outputs, status, lock and resume.

A run folder holds ``run.json`` (spec, versions, numerics, status, stage summaries),
``history.csv`` (one row per output interval, stages separated by ``#`` comment lines),
``input.lmp`` (everything LAMMPS executed), ``cloud.data`` (the initial cloud),
``log.lammps``, one restart file per completed stage and the dumps.

``run.json`` is the commit record: it is written atomically, and a stage counts as done
only once it is listed there with ``complete: true`` (after its restart file was written).
Its ``status`` is ``running`` / ``complete`` / ``failed`` (with ``reason``); a run killed
with SIGKILL stays ``running`` with no process holding the lock, which
:func:`folder_status` reports as ``interrupted``.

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
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import hashlib
import importlib.metadata as md
import json
import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Optional

from lammps_triax._version import __version__
from lammps_triax.lammps.mpi import mpi_rank_size
from lammps_triax.io import atomic_write_bytes, atomic_write_json, atomic_write_text, read_json
from lammps_triax.model.specs import RunSpec
from lammps_triax.lammps.driver import LammpsSession, RunFailed
from lammps_triax.workflows.executor import ENV_WORKER
from lammps_triax.lammps.plan import RunPlan, build_plan, cloud_data_text, prep_friction, write_cloud_data
from lammps_triax.lammps.signals import Terminated, sigterm_deferred  # Terminated: part of this module's API

#: files a run writes (removed by a forced restart of the run; anything else in the folder is kept)
RUN_FILES = ("run.json", "history.csv", "input.lmp", "cloud.data", "log.lammps", "cycles.csv")
#: the files of a run folder that every stage appends to
APPENDED = ("history.csv", "input.lmp", "log.lammps")


class RunFolderError(RuntimeError):
    """The run folder cannot be used as asked (locked, complete, another spec, ...)."""



class RunLock:
    """Exclusive lock on a run folder: ``flock`` on ``.lock``, which holds the owner's pid for messages.

    The kernel drops the lock when the process dies, so a folder left by ``kill -9`` is free
    again at once and no stale-lock guessing is needed.
    """

    def __init__(self, folder: Path):
        self.path = Path(folder) / ".lock"
        self._fd: Optional[int] = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise RunFolderError(f"{self.path.parent} is in use by {self.holder() or 'another process'}: "
                                 "a second program may not write into the same run folder") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"process {os.getpid()} on {platform.node()}\n".encode())
        self._fd = fd

    def holder(self) -> str:
        with contextlib.suppress(OSError):
            return self.path.read_text().strip()
        return ""

    def is_locked(self) -> bool:
        """True if some process holds the lock now (without taking it)."""
        if self.held:
            return True
        if not self.path.exists():
            return False
        fd = os.open(self.path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return True
        finally:
            os.close(fd)  # closing drops a lock we may just have taken
        return False

    def release(self) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        self.release()


def folder_status(folder) -> str:
    """``complete`` / ``failed`` / ``running`` (a live process holds it) / ``interrupted`` / ``empty``."""
    folder = Path(folder)
    try:
        rec = read_json(folder / "run.json")
    except (OSError, ValueError):
        return "empty"
    status = rec.get("status", "empty")
    if status == "running" and not RunLock(folder).is_locked():
        return "interrupted"
    return status


# -- versions -------------------------------------------------------------------------

def _git(root: Path, *args: str) -> Optional[str]:
    try:
        out = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def _checkout() -> Optional[Path]:
    """The source checkout the package runs from, or None for an installed wheel (whose site-packages
    may lie inside some other git repository, whose hash is not ours)."""
    root = Path(__file__).resolve().parents[2]
    return root if (root / "pyproject.toml").is_file() and (root / "templates").is_dir() else None


def git_hash() -> Optional[str]:
    """HEAD of the lammps_triax checkout, with ``-dirty`` when tracked files were changed."""
    root = _checkout()
    head = _git(root, "rev-parse", "HEAD") if root else None
    if head is None:
        return None
    dirty = (_git(root, "status", "--porcelain", "--untracked-files=no") or "").strip()
    return head.strip() + ("-dirty" if dirty else "")


def git_diff_sha1() -> Optional[str]:
    """SHA-1 of ``git diff HEAD`` (tracked changes), so that two dirty runs can be told apart."""
    root = _checkout()
    diff = _git(root, "diff", "HEAD") if root else None
    return hashlib.sha1(diff.encode()).hexdigest() if diff else None


PACKAGES = ("lammps", "mpich", "numpy", "pandas", "scipy", "jinja2", "MDAnalysis", "matplotlib", "tqdm")


def versions(lmp=None) -> dict:
    """What produced a run: lammps_triax (version, git hash), Python packages, LAMMPS version and packages."""
    pk = {}
    for name in PACKAGES:
        with contextlib.suppress(md.PackageNotFoundError):
            pk[name] = md.version(name)
    out = {"lammps_triax": __version__, "lammps_triax_git": git_hash(), "lammps_triax_diff_sha1": git_diff_sha1(),
           "python": platform.python_version(), "packages": pk, "host": platform.node(),
           "machine": platform.machine()}
    if lmp is not None:
        out["lammps_version"] = lmp.version()
        out["lammps_packages"] = list(lmp.installed_packages)
    return out


def worker_record() -> dict:
    """Who runs this attempt (run.json ``worker``): host and process, and, when the executor
    started it, the Dask worker's address and name and the task key (``LAMMPS_TRIAX_WORKER``)."""
    out = {"host": platform.node(), "pid": os.getpid()}
    with contextlib.suppress(ValueError, TypeError):
        out.update(json.loads(os.environ.get(ENV_WORKER) or "{}"))
    return out


# -- records --------------------------------------------------------------------------

def plan_record(plan: RunPlan) -> dict:
    c = plan.classes
    return {
        "n": plan.n, "cloud_side_m": plan.side, "cloud_solid_fraction": c.solid_volume() / plan.side**3,
        "size_classes": {"diameter_m": c.diameters.tolist(), "count": c.counts.tolist(), "basis": plan.spec.grading.basis},
        "d50_dem_m": plan.d50, "solid_volume_m3": c.solid_volume(),
        "dt_s": plan.dt, "dt_scale_s": plan.dt_scale, "dt_over_scale": plan.dt / plan.dt_scale,
        "friction_prep": prep_friction(plan.spec),
        "stages": [{"index": s.index, "kind": s.kind, "label": s.label, "budget_steps": s.budget,
                    "rate": s.rate, **{k: v for k, v in s.params.items() if k != "rate_record"},
                    **s.params.get("rate_record", {})} for s in plan.stages],
        "warnings": plan.warnings,
        **({"walls": {"Ew_Pa": plan.walls.Ew, "kn_N_per_m": [w.kn for w in plan.walls.params],
                      "friction": plan.walls.params[0].mu, "servo_every": plan.walls.servo_every,
                      "max_velocity_m_per_s": plan.walls.max_velocity,
                      "inner_cutoff_m": plan.walls.inner_cutoff}} if plan.walls is not None else {}),
        **({"packing": {"file": plan.packing.source, "box_m": plan.packing.L.tolist(),
                        "e": plan.packing.void_ratio()}} if plan.packing is not None else {}),
    }


def _friction_after(plan: RunPlan, stage_index: int) -> float:
    """Interparticle friction in force after stages 1..stage_index (pair_coeffs on resume)."""
    mu = prep_friction(plan.spec)
    for s in plan.stages[:stage_index]:
        if s.params.get("friction") is not None:
            mu = s.params["friction"]
    return mu


def truncate_history(path: Path, next_stage: int, last_step: int) -> None:
    """Keep what stages 1..next_stage−1 wrote: cut at the ``# stage <next_stage>:`` title line
    and drop any row past ``last_step`` (the end step of stage next_stage−1).

    Cutting by step alone would not do: a stage's first row carries the previous stage's end step.
    """
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        if line.startswith(f"# stage {next_stage}:"):
            break
        head = line.split(",", 1)[0].strip()
        if head.isdigit() and int(head) > last_step:
            break
        keep.append(line)
    atomic_write_text(path, "\n".join(keep) + "\n")


def _spec_changes(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two spec dicts."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            out += _spec_changes(old.get(k), new.get(k), f"{prefix}.{k}" if prefix else k)
        return out
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        return [c for i, (a, b) in enumerate(zip(old, new)) for c in _spec_changes(a, b, f"{prefix}[{i}]")]
    return [] if old == new else [prefix]


def _read_record(folder: Path) -> Optional[dict]:
    path = folder / "run.json"
    if not path.exists():
        return None
    try:
        return read_json(path)
    except ValueError:  # cannot happen with atomic writes, but a hand-edited file can be broken
        raise RunFolderError(f"{path} is not valid JSON; use --force to start the run again") from None


#: where a forced rerun keeps the run it replaces until it completes itself
REPLACED = "previous_run"


def _run_file(p: Path) -> bool:
    """One of the files a run writes (what :func:`_clean` removes and a forced rerun sets aside)."""
    return p.is_file() and (p.name in RUN_FILES or p.suffix == ".restart" or p.name.startswith("dump.")
                            or (p.name.startswith(".") and p.name.endswith(".tmp")) or _is_stage_file(p.name))


def foreign_files(folder: Path) -> list[str]:
    """Run outputs (history, restarts, dumps) in a folder that has no run.json to say what they are."""
    if not folder.is_dir() or (folder / "run.json").exists():
        return []
    return sorted(p.name for p in folder.iterdir() if p.is_file() and (
        p.name == "history.csv" or p.suffix == ".restart" or p.name.startswith("dump.")))


def _set_aside(folder: Path, previous: Optional[dict], force: bool) -> None:
    """Before a run from stage 1: with ``force``, move a complete run (or foreign data) into
    ``folder/previous_run``, so that a rerun killed before it completes loses neither; anything
    else of an earlier attempt (failed, interrupted, a forced rerun's own start) is removed, and
    a complete run set aside earlier stays."""
    if not folder.exists():
        return
    aside = folder / REPLACED
    keep = force and (previous.get("status") == "complete" if previous is not None
                      else bool(foreign_files(folder)) and not aside.exists())
    if not keep:
        _clean(folder)
        return
    import shutil
    if aside.exists():           # an older replaced run: the current one is newer and complete
        shutil.rmtree(aside)
    tmp = folder / f".{REPLACED}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    for p in list(folder.iterdir()):
        if _run_file(p):
            os.rename(p, tmp / p.name)
    os.rename(tmp, aside)


def drop_replaced(folder: Path) -> None:
    """The new run is complete: the run it replaced (:func:`_set_aside`) is no longer needed."""
    import shutil
    shutil.rmtree(Path(folder) / REPLACED, ignore_errors=True)


def history_digest(folder: Path) -> dict:
    """Size and SHA-1 of history.csv now (at the end of a stage): what resume checks the file against."""
    data = (folder / "history.csv").read_bytes() if (folder / "history.csv").exists() else b""
    return {"history_bytes": len(data), "history_sha1": hashlib.sha1(data).hexdigest()}


def intact_stages(folder: Path, stages: list[dict]) -> tuple[int, str]:
    """How many of the completed ``stages`` still have their history.csv rows, byte for byte
    (each stage record's ``history_bytes`` / ``history_sha1``), and what is wrong after them ("" if
    nothing).  Stages recorded without a digest (runs of older versions) count as intact when the
    file starts with its header."""
    path = folder / "history.csv"
    data = path.read_bytes() if path.exists() else None
    for k, st in enumerate(stages):
        what = f"the rows of stage {st['index']} ({st['label']})"
        if data is None:
            return k, "history.csv is missing"
        if "history_sha1" not in st:
            if not data.startswith(b"step,"):
                return k, "history.csv has lost its header line"
            continue
        if len(data) < st["history_bytes"]:
            return k, f"history.csv is shorter than {what} ({len(data)} < {st['history_bytes']} bytes)"
        if hashlib.sha1(data[:st["history_bytes"]]).hexdigest() != st["history_sha1"]:
            return k, f"{what} in history.csv were changed"
    return len(stages), ""


def _start_point(folder: Path, spec: RunSpec, previous: Optional[dict], force: bool,
                 resume: bool) -> tuple[Optional[int], list[dict]]:
    """Where to start: (first stage to run, completed stage records); (None, []) means skip (complete).

    Completed stages whose history.csv rows were lost or changed (:func:`intact_stages`) are run
    again from the restart before them (stage 1 from the cloud): a run is never continued, or
    skipped as complete, over a headerless or gapped history."""
    if previous is None:
        foreign = foreign_files(folder)
        if (folder / REPLACED).is_dir():     # a forced rerun killed before its first record
            if not (force or resume):
                raise RunFolderError(f"{folder} holds a forced rerun interrupted before it started; use --resume "
                                     f"or --force to run it; the complete run it replaces is kept in "
                                     f"{folder / REPLACED}")
            return 1, []
        if foreign and not force:
            raise RunFolderError(f"{folder} holds run files but no run.json ({', '.join(foreign[:3])}"
                                 f"{', ...' if len(foreign) > 3 else ''}): they are not a run of this package's "
                                 f"and are not overwritten; move them away, or use --force (which keeps them in "
                                 f"{REPLACED}/ until the new run completes)")
        return 1, []
    if force:
        return 1, []
    status = previous.get("status")
    state = "interrupted" if status == "running" else status
    changes = _spec_changes(previous.get("spec"), spec.to_dict())
    done = [s for s in previous.get("stages", []) if s.get("complete")]
    if status == "complete":
        if not resume:
            raise RunFolderError(f"{folder} holds a complete run; use --force to overwrite or --resume to skip it")
        if changes:
            raise RunFolderError(f"{folder} holds a complete run of another spec (changed: {', '.join(changes[:5])}); "
                                 "use --force to overwrite it or another output folder")
        if not intact_stages(folder, done)[1]:
            return None, []
        state = "complete but damaged"
    elif not resume:
        why = f" ({previous.get('reason')})" if previous.get("reason") else ""
        kept = f"; the complete run it replaces is kept in {folder / REPLACED}" if (folder / REPLACED).is_dir() else ""
        raise RunFolderError(f"{folder} holds a {state} run{why}; use --resume to continue it or --force to "
                             f"start again{kept}")
    if changes:
        raise RunFolderError(f"{folder} holds a {state} run of another spec (changed: {', '.join(changes[:5])}); "
                             "--resume continues only the same spec: use --force to start again")
    while done and not (folder / done[-1]["restart"]).exists():
        done.pop()
    k, why = intact_stages(folder, done)
    if why:
        import warnings
        warnings.warn(f"{folder}: {why}; stage {k + 1} and after are run again from "
                      + (f"the restart of stage {k}" if k else "the start") + " (the same rows, bit for bit)",
                      stacklevel=3)
        done = done[:k]
    return len(done) + 1, done


def _reason(exc: BaseException) -> str:
    if isinstance(exc, RunFailed):
        return str(exc)
    if isinstance(exc, Terminated):
        return "terminated by SIGTERM"
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (SIGINT / Ctrl-C)"
    return f"{type(exc).__name__}: {exc}"


# -- running ----------------------------------------------------------------------------

def _commands(text: str) -> list[str]:
    """LAMMPS input without its comment lines (the run's name is in them)."""
    return [ln for ln in text.splitlines() if not ln.lstrip().startswith("#")]


def _first_stage_text(plan: RunPlan) -> list:
    """What LAMMPS executes up to the end of stage 1 and its restart, apart from the chunk loop."""
    from lammps_triax.lammps.render import render_after_chunk, render_save_stage, render_setup, render_stage_begin, render_stage_end
    ctx = plan.context()
    st = plan.stages[0]
    return [_commands(render_setup(plan, ctx)), _commands(render_stage_begin(st, ctx)),
            _commands(render_after_chunk(st, ctx)), _commands(render_stage_end(st, ctx)),
            _commands(render_save_stage(st, ctx)), st.budget, st.chunk, plan.dt]


def first_stage_key(plan: RunPlan) -> str:
    """Hash of what decides a run's state at the end of stage 1 (:func:`_first_stage_text` and
    cloud.data without its title line): runs with the same key end stage 1 bit for bit alike.
    run.json records it, so that a sweep finds a complete run to start another from."""
    text = json.dumps([_first_stage_text(plan), cloud_data_text(plan).split("\n", 1)[1]], default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def first_stage_source(plan: RunPlan, source) -> tuple[Optional[dict], str]:
    """(stage-1 record, "") if the complete run in ``source`` has exactly this plan's first stage
    (same commands apart from comments, same cloud.data, same budget, chunks and time step) and
    kept its restart; else (None, why not).  Such a run ends stage 1 in the same state, bit for
    bit (serial runs are deterministic; a continued run equals an uninterrupted one,
    tests/test_resume.py), so :func:`run_spec` may start from it.  A source of several stages
    must have recorded the sizes of its files at the end of stage 1 (run.json's
    ``stage1_sizes``): what is copied of it is what a run of stage 1 alone would have written."""
    from lammps_triax.model.specs import run_spec_from_dict
    source = Path(source)
    import warnings
    try:
        rec = read_json(source / "run.json")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # (its own run gave them)
            other = build_plan(run_spec_from_dict(rec["spec"]))
    except Exception as exc:  # noqa: BLE001 - no usable source: the run computes stage 1 itself
        return None, f"no usable run in {source} ({type(exc).__name__}: {exc})"
    stages = rec.get("stages") or []
    if rec.get("status") != "complete" or not stages or not stages[0].get("complete"):
        return None, f"{source} holds no complete run"
    if len(stages) > 1 and not rec.get("stage1_sizes"):
        return None, f"{source} ran several stages and did not record its files' sizes after stage 1"
    if not plan.spec.output.restart_each_stage or not (source / stages[0]["restart"]).exists():
        return None, "no restart after stage 1"
    try:
        cloud = (source / "cloud.data").read_text().split("\n", 1)[1]
    except (OSError, IndexError):
        cloud = None
    if _first_stage_text(other) != _first_stage_text(plan) or cloud != cloud_data_text(plan).split("\n", 1)[1]:
        return None, f"{source} ran another first stage"
    return stages[0], ""


def _start_from_source(folder: Path, plan: RunPlan, source: Path) -> dict:
    """Copy what stage 1 of the run in ``source`` wrote (history, inputs, log, restart, dumps): of
    the files every stage appends to, the bytes they held at the end of stage 1 (the source's
    ``stage1_sizes``; whole files from a source without them, of one stage).  Returns the sizes
    of the copies."""
    import shutil
    label = plan.stages[0].label
    sizes = read_json(source / "run.json").get("stage1_sizes") or {}
    for name in APPENDED:
        if not (source / name).exists():
            continue
        if name in sizes:
            with open(source / name, "rb") as f:
                (folder / name).write_bytes(f.read(sizes[name]))
        else:
            shutil.copyfile(source / name, folder / name)
    for p in source.iterdir():
        if p.name.startswith((f"dump.1_{label}.", f"stage1_{label}")):
            shutil.copyfile(p, folder / p.name)
    return _sizes(folder)


def _sizes(folder: Path) -> dict:
    """Sizes (bytes) of the folder's :data:`APPENDED` files."""
    return {name: (folder / name).stat().st_size for name in APPENDED if (folder / name).exists()}


def run_spec(spec: RunSpec, folder, force: bool = False, resume: bool = False, progress: bool = True,
             plan: Optional[RunPlan] = None, first_stage_from=None) -> dict:
    """Run one spec in ``folder``; returns the run record (also in run.json).

    Raises RunFolderError when the folder may not be used as asked, and RunFailed (after
    recording status 'failed' with the reason and keeping every file) when a stage fails.
    ``plan`` overrides the plan built from ``spec`` (tests use it to bypass validation).
    ``first_stage_from``: a run folder (the density calibration's compression) whose first stage
    is this run's (:func:`first_stage_source`): a new run starts after it from its restart
    instead of computing it again; run.json's ``first_stage_from`` says so.  Otherwise ignored.

    Under MPI every rank calls this; rank 0 locks the folder and writes the records.
    """
    folder = Path(folder)
    rank, nranks = mpi_rank_size()
    plan = plan or build_plan(spec)
    lock = RunLock(folder) if rank == 0 else None
    with (lock or contextlib.nullcontext()), sigterm_deferred():
        previous = _read_record(folder)
        start_stage, done_stages = _start_point(folder, spec, previous, force, resume)
        if start_stage is None:
            return previous
        folder.mkdir(parents=True, exist_ok=True)
        now = _dt.datetime.now().isoformat(timespec="seconds")
        source, why_not = None, "the run continues an earlier attempt"
        if start_stage == 1 and first_stage_from is not None:
            source, why_not = first_stage_source(plan, first_stage_from)
        if start_stage == 1:
            if rank == 0:   # a forced rerun keeps a complete run (or foreign data) aside until it completes
                _set_aside(folder, previous, force)
            record = {"name": spec.name, "status": "running", "reason": None, "started": now,
                      "spec": spec.to_dict(), "seed": spec.sample.seed, "plan": plan_record(plan),
                      "first_stage_key": first_stage_key(plan),
                      "mpi_ranks": nranks, "stages": [], "resumes": []}
        else:
            record = dict(previous, status="running", reason=None, stages=done_stages)
            record.setdefault("resumes", []).append({"at": now, "from_stage": start_stage, "mpi_ranks": nranks,
                                                     "previous_status": previous.get("status"),
                                                     "previous_reason": previous.get("reason"),
                                                     "previous_worker": previous.get("worker")})
            if rank == 0:
                _prepare_resume(folder, plan, start_stage, done_stages[-1])
        if source is not None:   # stage 1 is another run's (a calibration's compression, a sweep's run): start after it
            if rank == 0:
                write_cloud_data(folder / "cloud.data", plan)
                record["stage1_sizes"] = _start_from_source(folder, plan, Path(first_stage_from))
            record["first_stage_from"] = {"folder": str(first_stage_from), "used": True, "wall_s": source.get("wall_s")}
            start_stage, done_stages = 2, [source]
            record["stages"] = list(done_stages)
        elif first_stage_from is not None:
            record["first_stage_from"] = {"folder": str(first_stage_from), "used": False, "why": why_not}
        for stale in ("summary", "failed_stage", "failed_step", "finished"):  # of the interrupted attempt
            record.pop(stale, None)
        write = (lambda: atomic_write_json(folder / "run.json", record)) if rank == 0 else (lambda: None)
        t0 = time.perf_counter()
        session = LammpsSession(plan, folder, log_append=start_stage > 1)
        record["versions"] = versions(session.lmp)
        record["worker"] = worker_record()
        bar = _ProgressBar(plan, enabled=progress and rank == 0)
        try:
            if start_stage == 1:
                session.setup()
            else:
                what = f"stage 1 from {first_stage_from}" if source is not None else "resumed"
                continue_from_restart(session, done_stages[-1]["restart"], start_stage - 1,
                                      note=f"{what}: stage {start_stage} ({now})")
            # first write only now: read_data/read_restart are collective, so under MPI every rank
            # has read the old run.json (and taken the same decision) before rank 0 replaces it
            write()
            for stage in plan.stages[start_stage - 1:]:
                res = session.run_stage(stage, progress=bar.update)
                bar.close_stage()
                record["stages"].append({"index": res.index, "label": res.label, "kind": stage.kind,
                                         "steps": res.steps, "end_step": session.step(), "wall_s": res.wall_s,
                                         "complete": True, "restart": f"stage{stage.index}_{stage.label}.restart",
                                         **res.state, **(history_digest(folder) if rank == 0 else {})})
                if stage.index == 1 and rank == 0:   # what a run that starts from this one copies
                    session.lmp.flush_buffers()   # (LAMMPS' log)
                    record["stage1_sizes"] = _sizes(folder)
                write()
            record["status"] = "complete"
        except BaseException as exc:
            record["status"] = "failed"
            record["reason"] = _reason(exc)
            if isinstance(exc, RunFailed):
                record["failed_stage"] = exc.stage.index if exc.stage is not None else None
                record["failed_step"] = exc.step
            raise
        finally:
            bar.close_stage()
            record["wall_s"] = time.perf_counter() - t0
            record["finished"] = _dt.datetime.now().isoformat(timespec="seconds")
            write()
            session.close()
        if rank == 0:
            try:
                record["summary"] = summarise(folder, record)
            except Exception as exc:  # noqa: BLE001 - a summary must not turn a complete run into a failure
                record["summary"] = {"error": f"{type(exc).__name__}: {exc}"}
            write()
            drop_replaced(folder)   # the new run is complete: the one it replaced may go
        return record


def same_run_key(spec) -> str:
    """What decides a run's result: its spec (a RunSpec or its dict) without name, notes and
    compare_with (two runs with the same key compute the same thing)."""
    d = dict(spec) if isinstance(spec, dict) else spec.to_dict()
    for k in ("name", "notes", "compare_with"):
        d.pop(k, None)
    return json.dumps(d, sort_keys=True, default=str)


def copy_run(source, spec: RunSpec, folder, force: bool = False, resume: bool = False) -> dict:
    """Give ``folder`` the complete run in ``source`` of a spec that computes the same (same
    :func:`same_run_key`) instead of running it again; its run.json names this spec and says
    ``copied_from``.  The folder rules are :func:`run_spec`'s (a complete run is kept with
    ``resume``, overwritten only with ``force``)."""
    import shutil
    source, folder = Path(source), Path(folder)
    rec = read_json(source / "run.json")
    if rec.get("status") != "complete" or same_run_key(rec["spec"]) != same_run_key(spec):
        raise RunFolderError(f"{source} holds no complete run of the same spec as {spec.name}")
    with RunLock(folder):
        previous = _read_record(folder)
        start, _ = _start_point(folder, spec, previous, force, resume)
        if start is None:
            return previous
        _set_aside(folder, previous, force)
        for p in source.iterdir():
            if p.is_file() and p.name not in (".lock", "run.json"):
                shutil.copyfile(p, folder / p.name)
        out = dict(rec, name=spec.name, spec=spec.to_dict(), copied_from=str(source))
        atomic_write_json(folder / "run.json", out)
        drop_replaced(folder)
    return out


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
    session.ctx["friction_prep"] = _friction_after(session.plan, after_stage)
    head = f"# ---- {note or 'continue'}: from {restart} ----\n"
    # 'run 0' initialises the computes, as the completed stages' runs had in the uninterrupted
    # run: a stage that opens with $(v_p) (undrained, cyclic) fails otherwise ("compute cannot
    # be invoked before initialization by a run"); it changes no state (tests/test_resume.py)
    prime = "# initialise computes before the next stage evaluates them\nrun 0 post no\n"
    try:
        session.execute(head + render_setup(session.plan, session.ctx) + prime)
    except Exception as exc:  # noqa: BLE001 - a broken or foreign restart file
        raise RunFailed(None, f"cannot continue from {restart}: {str(exc).strip()}") from None


def _is_stage_file(name: str) -> bool:
    """Per-stage tables of the cyclic stages: stage<i>_reversals.csv, stage<i>_shear.csv."""
    return name.startswith("stage") and name.endswith(("_reversals.csv", "_shear.csv"))


def _clean(folder: Path) -> None:
    """Remove outputs of an earlier (forced) run, keeping unrelated files."""
    if not folder.exists():
        return
    for p in folder.iterdir():
        if _run_file(p):
            p.unlink()


def summarise(folder: Path, record: dict) -> dict:
    """Headline numbers of a finished run (from history.csv and the stage records)."""
    from lammps_triax.postprocess.history import read_history
    out: dict = {}
    st = {s["label"]: s for s in record.get("stages", [])}
    for prep in ("equilibrate", "compress"):
        if prep in st:
            out["after_compression"] = {k: st[prep][k] for k in ("e", "p", "Z", "Zm", "sxx", "syy", "szz")}
            break
    try:
        h = read_history(folder / "history.csv")
    except (OSError, ValueError):
        return out
    for label in ("drained", "undrained"):
        sh = h[h.stage == label]
        if len(sh):
            i = sh.q_kPa.idxmax()
            out[label] = {"q_peak_kPa": float(sh.q_kPa[i]), "eps_a_at_peak": float(sh.eps_a[i]),
                          "eps_a_end": float(sh.eps_a.iloc[-1]), "eps_v_end": float(sh.eps_v.iloc[-1]),
                          "p_end_kPa": float(sh.p_kPa.iloc[-1]), "q_end_kPa": float(sh.q_kPa.iloc[-1]),
                          "I_max": float(sh.I.max())}
    # cyclic and DSS stages: per-cycle table (cycles.csv) and liquefaction (lammps_triax.postprocess.cyclic)
    from lammps_triax.postprocess.cyclic import summarise_cyclic
    cyc = summarise_cyclic(folder, record, h)
    if cyc:
        out["cyclic"] = cyc
    return out


class _ProgressBar:
    def __init__(self, plan: RunPlan, enabled: bool):
        self.plan = plan
        self.enabled = enabled
        self.bar = None
        self.stage = None

    def update(self, stage, steps_done: int, info: dict) -> None:
        if not self.enabled:
            return
        if self.stage is not stage:
            self.close_stage()
            from tqdm.auto import tqdm
            strain = "eps_a_end" in stage.params
            total = stage.params["eps_a_end"] * 100 if strain else None
            self.bar = tqdm(total=total, desc=f"{self.plan.spec.name}: {stage.label}", leave=False,
                            unit="%" if strain else " steps", disable=None, mininterval=1.0)
            self.stage = stage
            self._last = 0.0
        if "eps_a_end" in stage.params:
            val = info["eps_a"] * 100
            self.bar.update(max(val - self._last, 0))
            self._last = val
        else:
            self.bar.update(steps_done - self._last)
            self._last = steps_done
        self.bar.set_postfix(p_kPa=f"{info['p'] / 1e3:.1f}")

    def close_stage(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
            self.stage = None
