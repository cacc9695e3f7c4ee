"""The files of a run folder and the rules for reusing one.

A run folder holds ``run.json`` (:mod:`lammps_triax.model.record`), ``history.csv``,
``input.lmp``, ``cloud.data``, ``log.lammps``, one restart file per completed stage and the
dumps.  :func:`start_point` decides, from the folder's record and ``force`` / ``resume``,
whether a run starts from stage 1, continues after its last intact completed stage, is
skipped (complete) or is refused (:class:`~lammps_triax.runs.lock.RunFolderError`).
A forced rerun keeps the complete run it replaces in ``previous_run/`` until it completes
itself (:func:`set_aside`, :func:`drop_replaced`).
"""
from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path
from typing import Optional

from lammps_triax.io import atomic_write_text
from lammps_triax.model.specs import RunSpec
from lammps_triax.model.record import RunRecord, RunRecordError
from lammps_triax.runs.lock import RunFolderError, RunLock

#: files a run writes (removed by a forced restart of the run; anything else in the folder is kept)
RUN_FILES = ("run.json", "history.csv", "input.lmp", "cloud.data", "log.lammps", "cycles.csv")
#: the files of a run folder that every stage appends to
APPENDED = ("history.csv", "input.lmp", "log.lammps")
#: where a forced rerun keeps the run it replaces until it completes itself
REPLACED = "previous_run"


def _is_stage_file(name: str) -> bool:
    """Per-stage tables of the cyclic stages: stage<i>_reversals.csv, stage<i>_shear.csv."""
    return name.startswith("stage") and name.endswith(("_reversals.csv", "_shear.csv"))


def is_run_file(p: Path) -> bool:
    """One of the files a run writes (what :func:`clean_run_files` removes and a forced rerun sets aside)."""
    return p.is_file() and (p.name in RUN_FILES or p.suffix == ".restart" or p.name.startswith("dump.")
                            or (p.name.startswith(".") and p.name.endswith(".tmp")) or _is_stage_file(p.name))


def clean_run_files(folder: Path) -> None:
    """Remove outputs of an earlier (forced) run, keeping unrelated files."""
    if not folder.exists():
        return
    for p in folder.iterdir():
        if is_run_file(p):
            p.unlink()


def foreign_files(folder: Path) -> list[str]:
    """Run outputs (history, restarts, dumps) in a folder that has no run.json to say what they are."""
    if not folder.is_dir() or (folder / "run.json").exists():
        return []
    return sorted(p.name for p in folder.iterdir() if p.is_file() and (
        p.name == "history.csv" or p.suffix == ".restart" or p.name.startswith("dump.")))


def set_aside(folder: Path, previous: Optional[RunRecord], force: bool) -> None:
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
        clean_run_files(folder)
        return
    if aside.exists():           # an older replaced run: the current one is newer and complete
        shutil.rmtree(aside)
    tmp = folder / f".{REPLACED}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    for p in list(folder.iterdir()):
        if is_run_file(p):
            os.rename(p, tmp / p.name)
    os.rename(tmp, aside)


def drop_replaced(folder: Path) -> None:
    """The new run is complete: the run it replaced (:func:`set_aside`) is no longer needed."""
    shutil.rmtree(Path(folder) / REPLACED, ignore_errors=True)


def appended_sizes(folder: Path) -> dict:
    """Sizes (bytes) of the folder's :data:`APPENDED` files."""
    return {name: (folder / name).stat().st_size for name in APPENDED if (folder / name).exists()}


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


def spec_changes(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two spec dicts."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            out += spec_changes(old.get(k), new.get(k), f"{prefix}.{k}" if prefix else k)
        return out
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        return [c for i, (a, b) in enumerate(zip(old, new)) for c in spec_changes(a, b, f"{prefix}[{i}]")]
    return [] if old == new else [prefix]


def start_point(folder: Path, spec: RunSpec, previous: Optional[RunRecord], force: bool,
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
    changes = spec_changes(previous.get("spec"), spec.to_dict())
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


def folder_status(folder) -> str:
    """``complete`` / ``failed`` / ``running`` (a live process holds it) / ``interrupted`` / ``empty``
    (no run.json, or one that cannot be read)."""
    folder = Path(folder)
    try:
        rec = RunRecord.from_directory(folder)
    except (OSError, RunRecordError):
        return "empty"
    status = rec.get("status", "empty")
    if status == "running" and not RunLock(folder).is_locked():
        return "interrupted"
    return status
