"""Running a whole program: every run in its own folder, optionally several at once."""
from __future__ import annotations

import traceback
import warnings
from typing import Optional
from pathlib import Path

from lammps_triax.model.program import load_program
from lammps_triax.model.specs import RunSpec
from lammps_triax.model.validation import SpecError
from lammps_triax.lammps.driver import RunFailed
from lammps_triax.workflows.executor import Executor, Job, Outcome, check_jobs
from lammps_triax.runs.lock import RunFolderError
from lammps_triax.model.record import RunRecord
from lammps_triax.runs.folder import folder_status
from lammps_triax.runs.runner import run_spec


def check_lab_references(runs: list[RunSpec], lab_dir=None) -> None:
    """Before anything runs: every ``compare_with`` must name a test of the KFS database.

    A missing database folder only warns (the runs do not need it, the comparison after them
    does; a cluster may have no copy); an id the database does not hold is a SpecError.
    """
    wanted = [(s.name, s.compare_with) for s in runs if s.compare_with]
    if not wanted:
        return
    from lammps_triax.lab.kfsdb import LabDatabase, LabDataMissing
    try:
        ids = set(LabDatabase(lab_dir).ids())
    except LabDataMissing as exc:
        warnings.warn(f"{wanted[0][0]}.compare_with = {wanted[0][1]!r}: {exc} The runs go ahead; comparing them "
                      "with the lab tests will need the data.", stacklevel=2)
        return
    for name, test_id in wanted:
        if test_id not in ids:
            import difflib
            close = difflib.get_close_matches(test_id, sorted(ids), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise SpecError(f"{name}.compare_with = {test_id!r} is not a test of the KFS lab database{hint}; "
                            f"allowed: one of its {len(ids)} test ids ({', '.join(sorted(ids)[:4])}, ...)")


def _one(spec: RunSpec, folder: Path, force: bool, resume: bool, progress: bool,
         cache: Optional[Path] = None) -> tuple[str, str, str]:
    """Run one spec; with ``cache``, a first stage the preparation cache already holds (a density
    calibration's last compression) is not computed again (``runner.run_spec(first_stage_from)``)."""
    try:
        skip = resume and not force and folder_status(folder) == "complete"
        first = None
        if cache is not None and cache.exists():
            from lammps_triax.workflows.preparation import first_stage_folder
            first = first_stage_folder(spec, cache)
        rec = run_spec(spec, folder, force=force, resume=resume, progress=progress, first_stage_from=first)
        return spec.name, rec["status"], "already complete, skipped" if skip else ""
    except (RunFailed, RunFolderError) as exc:
        return spec.name, "failed", str(exc)
    except Exception as exc:  # noqa: BLE001 - a sweep reports and goes on
        return spec.name, "failed", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"


def program_paths(paths) -> list[Path]:
    """Program files from files and folders (a folder: its ``*.toml``, sorted)."""
    out = []
    for p in map(Path, [paths] if isinstance(paths, (str, Path)) else paths):
        if p.is_dir():
            found = sorted(p.glob("*.toml"))
            if not found:
                raise SpecError(f"no program (*.toml) in folder {p}")
            out += found
        else:
            out.append(p)
    return out


def run_program(program_path, out, force: bool = False, resume: bool = False, jobs: int = 1,
                only=None, progress: bool = True, inertial_number: Optional[float] = None,
                fast: bool = False, scheduler: Optional[str] = None) -> int:
    """Run one or several programs (files or folders of them) into ``out/<program name>/<run name>``;
    returns 0 if all runs complete.

    ``inertial_number``: run every shear stage at this target I instead of the program's rates
    (``lammps_triax.model.rates``; run.json records it).  ``fast``: every stage of a checked kind at the
    checked I (``RunSpec.with_verified_rates``) where that is faster.  Every run of every program
    and the density calibrations go through one :class:`~.executor.Executor` (:func:`_schedule`):
    here with ``jobs`` 1, else on ``jobs`` local worker processes or the Dask ``scheduler``.
    """
    check_jobs(jobs)
    if fast and inertial_number is not None:
        raise SpecError("give --fast or --inertial-number, not both")
    progs = [load_program(p) for p in program_paths(program_path)]
    names = [p.name for p in progs]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise SpecError(f"two programs share the name {dup[0]!r}: their run folders would collide")
    work = []   # (program name, spec)
    for prog in progs:
        runs = [r for r in prog.runs if not only or r.name in only]
        if inertial_number is not None:
            runs = [r.with_inertial_number(inertial_number) for r in runs]
        if fast:
            runs = [r.with_verified_rates() for r in runs]
        work += [(prog.name, r) for r in runs]
    if only:
        missing = set(only) - {r.name for _, r in work}
        if missing:
            raise RunFolderError(f"no run named {', '.join(sorted(missing))} in {program_path}")
    check_specs([s for _, s in work])
    cache = Path(out) / "_preparation"
    from lammps_triax.lammps.mpi import mpi_rank_size
    rank, _ = mpi_rank_size()
    say = print if rank == 0 else (lambda *a, **k: None)  # under mpirun every rank drives; one reports
    work, twins = _twins(work)
    # one run alone gains nothing from a cluster of local workers: it runs here, with its progress bar
    with Executor(1 if len(work) == 1 and not scheduler else jobs, scheduler, say=say,
                  progress=progress and rank == 0) as ex:
        results = _schedule(work, Path(out), cache, ex, force, resume, progress and rank == 0, say)
    for g, spec, (g0, spec0) in twins:   # the same run in another program: copied
        results.append(_copy(Path(out) / g0 / spec0.name, spec, Path(out) / g / spec.name, force, resume))
        say(_line(results[-1]), flush=True)
    failed = [r for r in results if r[1] != "complete"]
    where = Path(out) / names[0] if len(names) == 1 else Path(out)
    say(f"{len(results) - len(failed)} of {len(results)} runs complete in {where}", flush=True)
    return 1 if failed else 0


def _twins(work: list) -> tuple[list, list]:
    """``work`` without runs that compute what an earlier one does (same spec apart from name,
    notes and compare_with, ``runs.reuse.same_run_key``; e.g. a sample that two thesis tables
    share), and those as [(program, spec, (program, spec) of the one that runs)]."""
    from lammps_triax.runs.reuse import same_run_key
    first, keep, twins = {}, [], []
    for g, spec in work:
        k = same_run_key(spec)
        if k in first:
            twins.append((g, spec, first[k]))
        else:
            first[k] = (g, spec)
            keep.append((g, spec))
    return keep, twins


def _copy(source: Path, spec: RunSpec, folder: Path, force: bool, resume: bool) -> tuple[str, str, str]:
    from lammps_triax.model.specs import run_spec_from_dict
    from lammps_triax.runs.reuse import copy_run
    if folder_status(source) != "complete":
        return spec.name, "failed", f"not run: the same run {source} did not complete"
    # the source's spec as it ran (a density target resolved to its μ_prep, with the note), renamed
    ran = run_spec_from_dict(RunRecord.from_directory(source).spec)
    try:
        copy_run(source, ran.replace(name=spec.name, compare_with=spec.compare_with), folder, force=force, resume=resume)
    except RunFolderError as exc:
        return spec.name, "failed", str(exc)
    return spec.name, "complete", f"the same run as {source.parent.name}/{source.name}, copied"


def _resolve_and_run(spec: RunSpec, folder: Path, cache: Path, force: bool, resume: bool, progress: bool = False,
                     say=lambda s: None) -> tuple[str, str, str]:
    if _has_target(spec):
        from lammps_triax.workflows.preparation import resolve_targets
        try:
            spec = resolve_targets(spec, cache_dir=cache, say=say)
        except SpecError as exc:
            return spec.name, "failed", str(exc)
    return _one(spec, folder, force, resume, progress, cache)


def _schedule(work: list, out: Path, cache: Path, ex: Executor, force: bool, resume: bool, progress: bool,
              say) -> list:
    """Every run of ``work`` [(program name, spec)] through the executor ``ex``.

    1. The compressions that every density calibration of a cloud needs (its limits and the ends
       of the μ range at p′0, ``preparation.shared_compressions``), each once, in parallel.
    2. Every target is checked against them (an unreachable one stops everything before any run).
    3. The runs, those with a target first (their chains are the longest): each calibrates in its
       job (the search's own compressions; two runs with the same target share them through
       the cache's locks), then runs.  A job whose worker dies is retried and resumes its run.
    Only at the step from 1 to 3 may a worker wait for another; before this pool, the serial
    calibrations of the wall programs took most of their wall time (about 14 of 18 min).
    Each run's search depends only on its own cloud and target, so it finds the same μ_prep
    wherever and beside whatever it runs.
    """
    from lammps_triax.workflows.preparation import Store, calibrate, compress_cached, shared_compressions
    here = {"say": say} if ex.inline else {}   # (a worker's output goes nowhere)
    targeted = [s for _, s in work if _has_target(s)]
    shared, seen = [], set()
    for spec in targeted:
        store = Store(spec, cache)
        for mu, ps in shared_compressions(spec):
            k = (store.key, mu, tuple(ps))
            if k not in seen and store.find(mu, ps) is None:
                seen.add(k)
                shared.append(Job(compress_cached, (spec, mu, ps, cache), here, label=f"prep_{spec.name}_mu{mu:g}"))
    ex.run_all(shared, "a compression of the density calibrations")
    for spec in targeted:   # the reachability check reads the cache: no compression
        s = spec.sample
        calibrate(spec, target_rd=s.target_rd, target_e0=s.target_e0, cache_dir=cache, check_only=True)
    # targeted runs first (calibration + run), then the rest, each group in program order
    order = sorted(work, key=lambda gs: not _has_target(gs[1]))
    jobs = [Job(_resolve_and_run, (spec, out / g / spec.name, cache),
                dict(here, force=force, resume=resume, progress=progress and ex.inline), label=spec.name,
                folder=out / g / spec.name, retry_kwargs={"force": False, "resume": True}) for g, spec in order]
    results = []

    def done(o: Outcome) -> None:
        results.append(o.value if o.ok else (o.job.args[0].name, "failed", o.error))
        ex.write(_line(results[-1]))

    ex.run(jobs, on_done=done, desc="runs")
    return results


def _has_target(spec: RunSpec) -> bool:
    return spec.sample.target_rd is not None or spec.sample.target_e0 is not None


def check_specs(specs: list[RunSpec]) -> None:
    """Everything ``run`` checks before anything runs (``show`` checks the same): each spec's plan
    (box, time step, stage keys; a density target with any μ_prep standing in) and the lab ids."""
    from lammps_triax.lammps.plan import build_plan
    for spec in specs:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            build_plan(density_stand_in(spec))
    check_lab_references(specs)


def density_stand_in(spec: RunSpec) -> RunSpec:
    """For checking a spec with a density target before its calibration: any μ_prep stands in."""
    if not _has_target(spec) or spec.sample.mu_prep is not None:
        return spec   # (both given: build_plan reports it)
    import dataclasses
    return spec.replace(sample=dataclasses.replace(spec.sample, mu_prep=0.0, target_rd=None, target_e0=None))


def _line(r) -> str:
    name, status, msg = r
    return f"{name}: {status}" + (f" — {msg.splitlines()[0]}" if msg else "")
