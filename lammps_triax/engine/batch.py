"""Running a whole program: every run in its own folder, optionally several at once."""
from __future__ import annotations

import concurrent.futures as cf
import sys
import traceback
import warnings
from typing import Optional
from pathlib import Path

from ..program import load_program
from ..specs import RunSpec
from ..validation import SpecError
from .driver import RunFailed
from .runner import RunFolderError, folder_status, run_spec


def check_lab_references(runs: list[RunSpec], lab_dir=None) -> None:
    """Before anything runs: every ``compare_with`` must name a test of the KFS database.

    A missing database folder only warns (the runs do not need it, the comparison after them
    does; a cluster may have no copy); an id the database does not hold is a SpecError.
    """
    wanted = [(s.name, s.compare_with) for s in runs if s.compare_with]
    if not wanted:
        return
    from ..lab.kfsdb import LabDatabase, LabDataMissing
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


def _one(spec: RunSpec, folder: Path, force: bool, resume: bool, progress: bool) -> tuple[str, str, str]:
    try:
        skip = resume and not force and folder_status(folder) == "complete"
        rec = run_spec(spec, folder, force=force, resume=resume, progress=progress)
        return spec.name, rec["status"], "already complete, skipped" if skip else ""
    except (RunFailed, RunFolderError) as exc:
        return spec.name, "failed", str(exc)
    except Exception as exc:  # noqa: BLE001 - a sweep reports and goes on
        return spec.name, "failed", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"


def run_program(program_path, out, force: bool = False, resume: bool = False, jobs: int = 1,
                only=None, progress: bool = True, inertial_number: Optional[float] = None) -> int:
    """Run a program's runs into ``out/<program name>/<run name>``; returns 0 if all complete.

    ``inertial_number``: run every shear stage at this target I instead of the program's rates
    (``lammps_triax.rates``; run.json records it)."""
    from ..engine.plan import build_plan
    prog = load_program(program_path)
    runs = [r for r in prog.runs if not only or r.name in only]
    if inertial_number is not None:
        runs = [r.with_inertial_number(inertial_number) for r in runs]
    if only and len(runs) != len(set(only)):
        missing = set(only) - {r.name for r in runs}
        raise RunFolderError(f"no run named {', '.join(sorted(missing))} in {program_path}")
    for spec in runs:  # every spec is checked before anything runs
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            build_plan(density_stand_in(spec))
    check_lab_references(runs)
    if any(_has_target(s) for s in runs):
        # target_rd / target_e0 -> mu_prep by calibrating on each run's own cloud (cached in
        # OUT/_preparation); the preparation module runs compressions through this engine, so
        # it is imported here, when needed, not at the top
        from ..preparation import resolve_targets
        runs = [resolve_targets(s, cache_dir=Path(out) / "_preparation", say=print) for s in runs]
    base = Path(out) / prog.name
    from .._mpi import mpi_rank_size
    rank, _ = mpi_rank_size()
    say = print if rank == 0 else (lambda *a, **k: None)  # under mpirun every rank drives; one reports
    results = []
    if jobs <= 1 or len(runs) == 1:
        for spec in runs:
            results.append(_one(spec, base / spec.name, force, resume, progress))
            say(_line(results[-1]), flush=True)
    else:
        from tqdm.auto import tqdm
        with cf.ProcessPoolExecutor(max_workers=jobs) as ex, tqdm(total=len(runs), desc=prog.name, unit="run",
                                                                  disable=None) as bar:
            futs = [ex.submit(_one, spec, base / spec.name, force, resume, False) for spec in runs]
            for f in cf.as_completed(futs):
                results.append(f.result())
                bar.write(_line(results[-1]))
                bar.update()
    failed = [r for r in results if r[1] != "complete"]
    say(f"{len(results) - len(failed)} of {len(results)} runs complete in {base}", flush=True)
    return 1 if failed else 0


def _has_target(spec: RunSpec) -> bool:
    return spec.sample.target_rd is not None or spec.sample.target_e0 is not None


def density_stand_in(spec: RunSpec) -> RunSpec:
    """For checking a spec with a density target before its calibration: any μ_prep stands in."""
    if not _has_target(spec) or spec.sample.mu_prep is not None:
        return spec   # (both given: build_plan reports it)
    import dataclasses
    return spec.replace(sample=dataclasses.replace(spec.sample, mu_prep=0.0, target_rd=None, target_e0=None))


def _line(r) -> str:
    name, status, msg = r
    return f"{name}: {status}" + (f" — {msg.splitlines()[0]}" if msg else "")
