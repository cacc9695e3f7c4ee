"""run.json: the typed run record (:class:`RunRecord`) and the folder status it gives.

Every writer and reader of a run folder's ``run.json`` goes through :class:`RunRecord`: the
runner (:func:`lammps_triax.runs.runner.run_spec`), the twin copy
(:func:`lammps_triax.runs.reuse.copy_run`), the deck collector
(:func:`lammps_triax.runs.export.collect`) and the YADE cross-check's LAMMPS shear runs
(:mod:`lammps_triax.yade.harness`, ``code = "lammps"``), and the readers above them.

The file is versioned: :data:`SCHEMA_VERSION` is written as ``record_version``; a file
without it is version 0 (every record written before the key existed, e.g. the committed
``analysis/results/**/run.json``) and has the same keys.  Keys and values are those the
package always wrote: :meth:`RunRecord.to_dict` writes only the fields that are set, so a
record read and written again holds the same keys.  A file that is not JSON, not an object,
of a newer version or with keys this version does not know is refused with one line
(:class:`RunRecordError`).

The README's run.json table (section "Outputs") lists every field; tests/test_run_record.py
checks the two against each other.

Another run folder named in a record (``first_stage_from.folder``, ``copied_from``) is written
relative to the folder that holds this run's folder (:func:`record_path`), so that a committed or
moved set of runs names no machine path; :func:`resolve_record_path` reads it back (an absolute
path, as records before this rule hold, stays absolute).
"""
from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from lammps_triax.io import atomic_write_json


class RunFolderError(RuntimeError):
    """The run folder cannot be used as asked (locked, complete, another spec, a damaged record ...)."""

#: the version of run.json's schema that this package writes (``record_version``)
SCHEMA_VERSION = 1
#: the key of run.json that holds the schema version (absent: version 0)
VERSION_KEY = "record_version"
#: the file name of the record in a run folder
RECORD_FILE = "run.json"
STATUSES = ("running", "complete", "failed")


class _Unset:
    """A field that the record does not hold (not written to run.json; ``None`` is written as null)."""
    _it = None

    def __new__(cls):
        if cls._it is None:
            cls._it = super().__new__(cls)
        return cls._it

    def __bool__(self):
        return False

    def __repr__(self):
        return "UNSET"

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self


UNSET: Any = _Unset()


def _f(doc: str):
    return field(default=UNSET, metadata={"doc": doc})


class RunRecordError(RunFolderError, ValueError):
    """run.json cannot be read as a run record (not JSON, not an object, unknown version or keys)."""


@dataclass
class RunRecord:
    """One run folder's run.json.  A field left :data:`UNSET` is not in the file.

    Written by the runner for runs of a spec (``name`` ... ``summary``), by ``copy_run``
    (``copied_from``), by ``collect`` for exported decks (``source = "deck"``) and by the YADE
    cross-check for its LAMMPS shear runs (``code``, ``key``, ``remap``, ``dt``, ``steps``,
    ``end_state``, ``history_every``).
    """
    name: str = _f("the run's name (spec.name)")
    status: str = _f("`running`, `complete` or `failed`")
    reason: Optional[str] = _f("why the run failed (null unless failed)")
    started: str = _f("when the first attempt started (ISO time)")
    spec: dict = _f("the run's spec (RunSpec.to_dict())")
    seed: int = _f("the cloud's seed (spec.sample.seed)")
    plan: dict = _f("the plan as run: n, cloud, size classes, d50, time step, friction, stages with their rate records, walls, packing, warnings")
    first_stage_key: str = _f("hash of what decides the state at the end of stage 1 (runs.reuse.first_stage_key)")
    mpi_ranks: int = _f("MPI ranks of the first attempt")
    stages: list = _f("completed stages: index, label, kind, steps, end step, wall time, restart, end state, history.csv size and SHA-1")
    resumes: list = _f("one entry per resumed attempt: when, from which stage, ranks, previous status, reason and worker")
    stage1_sizes: dict = _f("sizes of history.csv, input.lmp and log.lammps at the end of stage 1 (what a run that starts from this one copies)")
    first_stage_from: dict = _f("the run folder whose stage 1 this run started from (folder, relative to this run's parent folder; used; wall_s or why not)")
    versions: dict = _f("lammps_triax version, git hash and diff hash, Python packages, LAMMPS version and packages, host")
    worker: dict = _f("who ran the last attempt: host, process and, through the executor, the Dask worker and task key")
    failed_stage: Optional[int] = _f("the stage that failed (failed runs)")
    failed_step: Optional[int] = _f("the step at which it failed (failed runs)")
    wall_s: float = _f("wall time of the last attempt (s)")
    finished: str = _f("when the last attempt ended (ISO time)")
    summary: dict = _f("headline numbers: state after compression, peak and end of each shear stage, cyclic summary")
    copied_from: str = _f("the run folder this complete run was copied from (a run of the same spec under another name; relative to this run's parent folder)")
    source: str = _f("`deck`: collected from an exported deck (`lammps-triax collect`)")
    code: str = _f("the engine that ran it, where the folder is a cross-check's (`lammps`)")
    key: dict = _f("cross-check shear runs: the shear spec and restart the run is of")
    remap: str = _f("cross-check shear runs: the kinematics (numerics.remap)")
    dt: float = _f("cross-check shear runs: the time step (s)")
    steps: int = _f("cross-check shear runs: steps run")
    end_state: dict = _f("cross-check shear runs: the state at the end of the stage")
    history_every: int = _f("cross-check shear runs: steps between history rows")

    # -- dict / file ------------------------------------------------------------------------

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    def to_dict(self) -> dict:
        """run.json's object: the version, then every field that is set, in field order."""
        out: dict = {VERSION_KEY: SCHEMA_VERSION}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is not UNSET:
                out[f.name] = v
        return out

    @classmethod
    def from_dict(cls, data, where: str = "run record") -> "RunRecord":
        """The record of run.json's object ``data`` (of any version up to :data:`SCHEMA_VERSION`)."""
        if not isinstance(data, dict):
            raise RunRecordError(f"{where} is not a run record (a JSON {type(data).__name__}, not an object)")
        data = dict(data)
        version = data.pop(VERSION_KEY, 0)
        if not isinstance(version, int) or isinstance(version, bool) or version < 0:
            raise RunRecordError(f"{where} has a bad {VERSION_KEY} ({version!r})")
        if version > SCHEMA_VERSION:
            raise RunRecordError(f"{where} is of record version {version}, newer than this lammps_triax's "
                                 f"{SCHEMA_VERSION}: read it with a newer lammps_triax")
        names = set(cls.field_names())
        unknown = sorted(k for k in data if k not in names)
        if unknown:
            raise RunRecordError(f"{where} is not a run record of version {version} (unknown keys: "
                                 f"{', '.join(map(str, unknown[:5]))}{', ...' if len(unknown) > 5 else ''})")
        if "status" in data and data["status"] not in STATUSES:
            raise RunRecordError(f"{where} has an unknown status {data['status']!r}")
        for k, t in (("stages", list), ("resumes", list), ("spec", dict), ("plan", dict)):
            if k in data and not isinstance(data[k], t):
                raise RunRecordError(f"{where}: {k} is not a JSON {'array' if t is list else 'object'}")
        if any(not isinstance(s, dict) for s in data.get("stages", [])):
            raise RunRecordError(f"{where}: stages holds an entry that is not an object")
        return cls(**data)

    @classmethod
    def read(cls, path) -> "RunRecord":
        """The record in the file ``path``: FileNotFoundError if there is none, RunRecordError if it is damaged."""
        path = Path(path)
        text = path.read_text()
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise RunRecordError(f"{path} is not valid JSON ({exc.msg}, line {exc.lineno}): a damaged run record") from None
        return cls.from_dict(data, where=str(path))

    @classmethod
    def from_directory(cls, folder) -> "RunRecord":
        """The record of the run folder ``folder`` (its run.json): FileNotFoundError if it has none,
        RunRecordError if it is damaged."""
        return cls.read(Path(folder) / RECORD_FILE)

    def write(self, folder) -> Path:
        """Write run.json into ``folder`` atomically (temporary file + rename); returns its path."""
        path = Path(folder) / RECORD_FILE
        atomic_write_json(path, self.to_dict())
        return path

    def replace(self, **changes) -> "RunRecord":
        return dataclasses.replace(self, **changes)

    def get(self, name: str, default=None):
        """A field's value, ``default`` if it is not set."""
        v = getattr(self, name)
        return default if v is UNSET else v

    def is_set(self, name: str) -> bool:
        return getattr(self, name) is not UNSET

    def unset(self, *names: str) -> None:
        for n in names:
            setattr(self, n, UNSET)


def read_record(folder) -> Optional[RunRecord]:
    """The record of ``folder``, or None if it has no run.json (RunRecordError if it is damaged)."""
    try:
        return RunRecord.from_directory(folder)
    except FileNotFoundError:
        return None


def record_path(other, folder) -> str:
    """How the record of the run folder ``folder`` names the run folder ``other``: relative to
    ``folder``'s parent (the runs folder that holds it), e.g. ``"base-1a2b"`` beside it or
    ``"../_preparation/runs/KEY/NAME"``; both resolved first, so that ``..`` means what the file
    system makes of it.  Absolute only where no relative path exists (another drive)."""
    try:
        return os.path.relpath(Path(other).resolve(), Path(folder).resolve().parent)
    except ValueError:
        return str(Path(other).resolve())


def resolve_record_path(value, folder) -> Path:
    """The run folder that the record of ``folder`` names ``value`` (:func:`record_path`): an
    absolute path (records written before the rule) as it is, a relative one against ``folder``'s parent."""
    p = Path(value)
    return p if p.is_absolute() else Path(folder).parent / p
