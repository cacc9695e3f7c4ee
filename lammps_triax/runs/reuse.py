"""The keys that say "the same run", and the reuse they allow.

Three identities, each a string or a check whose value is stored or compared across
versions (run folders and caches written earlier stay valid only while they are unchanged):

* :func:`same_run_key`: the same *result* (the spec without name, notes and compare_with):
  a run that two programs share under different names runs once and is copied
  (:func:`copy_run`, run.json ``copied_from``);
* :func:`first_stage_key`: the same *state at the end of stage 1* (the LAMMPS commands up to
  it and the cloud): recorded in run.json, so a sweep finds a complete run to start another from;
* :func:`first_stage_source`: the check, against one source run folder, that it holds exactly
  this plan's stage 1 with its restart; :func:`start_from_source` copies what that stage wrote.
"""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Optional

from lammps_triax.lammps.plan import RunPlan, build_plan, cloud_data_text
from lammps_triax.model.specs import RunSpec
from lammps_triax.runs.folder import APPENDED, appended_sizes, drop_replaced, set_aside, start_point
from lammps_triax.runs.lock import RunFolderError, RunLock
from lammps_triax.model.record import RunRecord, read_record, record_path


def same_run_key(spec) -> str:
    """Identifies what a run computes: the JSON (sorted keys) of its spec, a RunSpec or its dict,
    without ``name``, ``notes`` and ``compare_with``.  Two runs with the same key compute the
    same thing, bit for bit, so one may be copied for the other (:func:`copy_run`)."""
    d = dict(spec) if isinstance(spec, dict) else spec.to_dict()
    for k in ("name", "notes", "compare_with"):
        d.pop(k, None)
    return json.dumps(d, sort_keys=True, default=str)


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
    """Identifies a run's state at the end of stage 1: the first 16 hex digits of the SHA-1 of
    the JSON of [:func:`_first_stage_text` (the commands up to the end of stage 1 and its restart,
    without comments; stage 1's budget and chunk; the time step), cloud.data without its title
    line].  Runs with the same key end stage 1 bit for bit alike (serial).  run.json records it
    (``first_stage_key``), so that a sweep finds a complete run to start another from."""
    text = json.dumps([_first_stage_text(plan), cloud_data_text(plan).split("\n", 1)[1]], default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def first_stage_source(plan: RunPlan, source) -> tuple[Optional[dict], str]:
    """Whether the run folder ``source`` holds this plan's stage 1: (its stage-1 record, "") if
    its run is complete and has exactly this plan's first stage (same commands apart from
    comments, same cloud.data, same budget, chunks and time step) and kept its restart; else
    (None, why not).  Such a run ends stage 1 in the same state, bit for bit (serial runs are
    deterministic; a continued run equals an uninterrupted one, tests/test_resume.py), so
    :func:`~lammps_triax.runs.runner.run_spec` may start from it.  A source of several stages
    must have recorded the sizes of its files at the end of stage 1 (run.json's
    ``stage1_sizes``): what is copied of it is what a run of stage 1 alone would have written."""
    from lammps_triax.model.specs import run_spec_from_dict
    source = Path(source)
    import warnings
    try:
        rec = RunRecord.from_directory(source)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # (its own run gave them)
            other = build_plan(run_spec_from_dict(rec.spec))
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


def start_from_source(folder: Path, plan: RunPlan, source: Path) -> dict:
    """Copy what stage 1 of the run in ``source`` wrote (history, inputs, log, restart, dumps): of
    the files every stage appends to, the bytes they held at the end of stage 1 (the source's
    ``stage1_sizes``; whole files from a source without them, of one stage).  Returns the sizes
    of the copies."""
    label = plan.stages[0].label
    sizes = RunRecord.from_directory(source).get("stage1_sizes") or {}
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
    return appended_sizes(folder)


def copy_run(source, spec: RunSpec, folder, force: bool = False, resume: bool = False) -> dict:
    """Give ``folder`` the complete run in ``source`` of a spec that computes the same (same
    :func:`same_run_key`) instead of running it again; its run.json names this spec and says
    ``copied_from`` (``source`` relative to ``folder``'s parent, :func:`~lammps_triax.model.record.record_path`).  The folder rules are :func:`~lammps_triax.runs.runner.run_spec`'s (a
    complete run is kept with ``resume``, overwritten only with ``force``).  Returns the record
    (as a dict)."""
    source, folder = Path(source), Path(folder)
    rec = RunRecord.from_directory(source)
    if rec.get("status") != "complete" or same_run_key(rec.spec) != same_run_key(spec):
        raise RunFolderError(f"{source} holds no complete run of the same spec as {spec.name}")
    with RunLock(folder):
        previous = read_record(folder)
        start, _ = start_point(folder, spec, previous, force, resume)
        if start is None:
            return previous.to_dict()
        set_aside(folder, previous, force)
        for p in source.iterdir():
            if p.is_file() and p.name not in (".lock", "run.json"):
                shutil.copyfile(p, folder / p.name)
        out = rec.replace(name=spec.name, spec=spec.to_dict(), copied_from=record_path(source, folder))
        out.write(folder)
        drop_replaced(folder)
    return out.to_dict()
