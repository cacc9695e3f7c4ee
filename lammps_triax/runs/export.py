"""HPC export: one self-contained LAMMPS deck per run, rendered from the same templates as
the Python driver (``templates/deck.lmp.j2`` strings together ``setup.lmp.j2`` and each
stage's begin/end macros with the ``chunk_loop`` macro), so the deck runs with
``mpirun -np N lmp -in in.lmp`` and needs no Python.

Layout written by :func:`export_program`::

    DECK_DIR/<program>/
        README.md            how to run the decks (serial, MPI, job arrays)
        jobs.txt             one line per run: folder and command line (for job arrays)
        submit_slurm.sh      a SLURM array script reading jobs.txt
        <run>/in.lmp         the deck
        <run>/cloud.data     the initial particle cloud
        <run>/spec.json      the run's spec and plan (used by ``collect``)

:func:`collect` turns a finished deck folder into a run folder (run.json with status and
stage summaries parsed from the deck's ``STAGE_DONE`` lines) that ``lammps-triax plot`` and
the analysis package read exactly as a Python run's folder.
"""
from __future__ import annotations

import datetime as _dt
import os
import re
import shlex
import subprocess
import warnings
from pathlib import Path
from typing import Optional

from lammps_triax.io import atomic_write_json, atomic_write_text, read_json
from lammps_triax.model.program import load_program
from lammps_triax.model.specs import RunSpec, preparation_stages
from lammps_triax.lammps.plan import RunPlan, build_plan, write_cloud_data
from lammps_triax.lammps.render import render_deck
from lammps_triax.runs.folder import clean_run_files, is_run_file
from lammps_triax.runs.lock import RunFolderError
from lammps_triax.runs.provenance import versions
from lammps_triax.model.record import RunRecord
from lammps_triax.runs.summary import friction_after, plan_record, summarise

DECK = "in.lmp"


PREP_DECK, SHEAR_DECK, SHEAR_LOG = "prep.lmp", "shear.lmp", "log.shear.lammps"


def export_run(spec: RunSpec, folder, plan: Optional[RunPlan] = None, prepare_serial: bool = False) -> Path:
    """Write one run's deck folder; returns the path of ``in.lmp``.

    ``prepare_serial``: also write ``prep.lmp`` (the preparation stages, run serially) and
    ``shear.lmp`` (the rest, from the preparation's restart, for ``mpirun``): preparing on
    several ranks biased the packings (issue 7 note), shearing on several ranks did not."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    plan = plan or build_plan(spec)
    ctx = plan.context()
    ctx["restart_each_stage"] = spec.output.restart_each_stage
    k = len(preparation_stages(plan.stages))
    if prepare_serial:
        if not spec.output.restart_each_stage:
            raise ValueError(f"{spec.name}: prepare_serial needs output.restart_each_stage = true (the shear deck "
                             "reads the preparation's restart)")
        if k == 0 or k == len(plan.stages):
            raise ValueError(f"{spec.name}: prepare_serial needs preparation stages followed by a shear stage")
    write_cloud_data(folder / ctx["data_file"], plan)
    atomic_write_text(folder / DECK, render_deck(plan, ctx))
    if prepare_serial:
        last = plan.stages[k - 1]
        atomic_write_text(folder / PREP_DECK, render_deck(plan, ctx, plan.stages[:k]))
        shear_ctx = {**ctx, "restart_file": f"stage{last.index}_{last.label}.restart",
                     "friction_prep": friction_after(plan, k)}
        atomic_write_text(folder / SHEAR_DECK, render_deck(plan, shear_ctx, plan.stages[k:]))
    atomic_write_json(folder / "spec.json", {"name": spec.name, "spec": spec.to_dict(), "plan": plan_record(plan),
                                             "exported": _dt.datetime.now().isoformat(timespec="seconds"),
                                             "versions": versions()})
    return folder / DECK


def deck_results(folder: Path) -> list[str]:
    """Outputs of a deck that ran in ``folder`` (history, logs, restarts, dumps, run.json)."""
    if not folder.is_dir():
        return []
    return sorted(p.name for p in folder.iterdir() if is_run_file(p) and p.name != "cloud.data"
                  or p.name == SHEAR_LOG)


def export_program(program_path, out, prepare_serial: bool = False, force: bool = False) -> list[Path]:
    """Write every run's deck folder under ``out/<program>``.  A folder that holds a run's results
    is refused (before anything is written) unless ``force``, which removes them: a new deck over
    old results would make ``collect`` pair the new spec with the old data."""
    prog = load_program(program_path)
    base = Path(out) / prog.name
    for spec in prog.runs:
        found = deck_results(base / spec.name)
        if found and not force:
            raise RunFolderError(f"{base / spec.name} holds the results of a deck that ran ({', '.join(found[:3])}"
                                 f"{', ...' if len(found) > 3 else ''}); collect them or move them away, or use "
                                 "--force to export over them (they are removed)")
    if force:
        for spec in prog.runs:
            clean_run_files(base / spec.name)
            (base / spec.name / SHEAR_LOG).unlink(missing_ok=True)
    decks = []
    for spec in prog.runs:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            decks.append(export_run(spec, base / spec.name, prepare_serial=prepare_serial))
    if prepare_serial:
        lines = [f"{spec.name} cd {spec.name} && lmp -in {PREP_DECK} -log log.lammps && "
                 f"mpirun -np ${{NP:-1}} lmp -in {SHEAR_DECK} -log {SHEAR_LOG}" for spec in prog.runs]
    else:
        lines = [f"{spec.name} cd {spec.name} && mpirun -np ${{NP:-1}} lmp -in {DECK} -log log.lammps" for spec in prog.runs]
    atomic_write_text(base / "jobs.txt", "\n".join(lines) + "\n")
    atomic_write_text(base / "submit_slurm.sh", _SLURM.format(n=len(prog.runs)))
    os.chmod(base / "submit_slurm.sh", 0o755)
    atomic_write_text(base / "README.md", _README.format(name=prog.name, n=len(prog.runs),
                                                         runs="\n".join(f"- `{s.name}/`" for s in prog.runs)))
    return decks


_SLURM = """#!/bin/bash
# One array task per run (line of jobs.txt). Adjust partition, time and tasks to your cluster.
#SBATCH --array=1-{n}
#SBATCH --ntasks=4
#SBATCH --time=04:00:00
set -euo pipefail
# sbatch runs a copy of this script from its spool folder: the decks are where it was submitted
cd "${{SLURM_SUBMIT_DIR:-$(dirname "$0")}}"
line=$(sed -n "${{SLURM_ARRAY_TASK_ID}}p" jobs.txt)
run=${{line%% *}}
cd "$run"
srun lmp -in in.lmp -log log.lammps
"""

_README = """# LAMMPS decks: {name}

Exported by `lammps-triax export`; {n} run(s), one folder each:

{runs}

Each folder holds `in.lmp` (all stages), `cloud.data` (the initial particles) and
`spec.json` (what was asked for). Run a deck where it lies:

    cd <run>
    lmp -in in.lmp                       # serial
    mpirun -np 4 lmp -in in.lmp          # MPI (pair granular has no OpenMP variant)

A deck writes the same `history.csv`, restart files and dumps as the Python driver, and prints
`STAGE_DONE` lines; it stops with `quit 2` and an `ERROR:` line if a stage misses its end
criterion. `jobs.txt` has one line per run (folder, command) for job arrays;
`submit_slurm.sh` is an example array script. Afterwards

    lammps-triax collect <this folder or a run folder>

turns the finished folders into run folders (run.json) that `lammps-triax plot` and the
analysis package read.

Note (LAMMPS 22 Jul 2025, 1000 spheres, dense, drained at 0.5 /s, 12 seeds, analysis/mpi_vs_serial.py):
whole decks on 2 ranks against serial decks: q at 5 % +1.0 % ± 1.7 % (the same within the seed
scatter), but q at 1 % and 2 % +3.3 % ± 1.2 % and +3.5 % ± 1.1 %: the packings a 2-rank
preparation makes are slightly stiffer at small strain. A serially prepared packing sheared on 2
ranks agrees with the serial shear to 0.2 % ± 0.15 % at every strain (analysis/mpi_shear_only.py).
For small-strain work prepare serially and shear in parallel: `lammps-triax export
--prepare-serial` also writes prep.lmp and shear.lmp in each folder,

    lmp -in prep.lmp -log log.lammps && mpirun -np 4 lmp -in shear.lmp -log log.shear.lammps

(bit for bit the one-piece deck when both run serially; collect reads both logs).
"""

_STAGE_DONE = re.compile(r"^STAGE_DONE (\d+) (\S+) step (\S+)((?: \S+ \S+)*)$")


#: how far a strain-controlled stage's recorded end strain may lie from its eps_a_end
END_STRAIN_TOL = 1e-4


def data_mismatch(planned: list[dict], done: list[dict]) -> str:
    """What in a deck's STAGE_DONE records contradicts its spec.json plan ("" if nothing): a stage
    index or label the plan does not have there, or a strain-controlled stage that ended at
    another strain than its eps_a_end."""
    for st in done:
        i = st["index"]
        if not 1 <= i <= len(planned) or planned[i - 1]["label"] != st["label"]:
            want = planned[i - 1]["label"] if 1 <= i <= len(planned) else "none"
            return f"stage {i} ran as {st['label']!r}, the plan has {want!r}"
        end = planned[i - 1].get("eps_a_end")
        if end is not None and "eps_a" in st and abs(st["eps_a"] - end) > END_STRAIN_TOL:
            return f"stage {i} ({st['label']}) ended at eps_a = {st['eps_a']:.6g}, the plan's eps_a_end is {end:g}"
    return ""


def collect(folder) -> list[Path]:
    """Turn finished deck run folders (folder itself or its sub-folders) into run folders."""
    folder = Path(folder)
    runs = [folder] if (folder / "spec.json").exists() else sorted(p.parent for p in folder.glob("*/spec.json"))
    if not runs:
        raise FileNotFoundError(f"no exported deck (spec.json) in {folder}")
    out = []
    for run in runs:
        meta = read_json(run / "spec.json")
        # a split run (prep.lmp, then shear.lmp) logs in two files, in that order
        text = "".join(p.read_text() for p in (run / "log.lammps", run / SHEAR_LOG) if p.exists())
        stages = []
        for line in text.splitlines():
            m = _STAGE_DONE.match(line.strip())
            if m:
                i, label, step, rest = m.groups()
                kv = rest.split()
                state = {k: float(v) for k, v in zip(kv[::2], kv[1::2])}
                stages.append({"index": int(i), "label": label, "end_step": int(float(step)), "complete": True,
                               "restart": f"stage{i}_{label}.restart", **state})
        n_stages = len(meta["plan"]["stages"])
        status = "complete" if len(stages) == n_stages else "failed"
        err = next((ln.strip() for ln in text.splitlines() if ln.strip().startswith("ERROR")), None)
        mismatch = data_mismatch(meta["plan"]["stages"], stages)
        if mismatch:
            status, err = "failed", (f"the results do not match spec.json ({mismatch}): the deck was exported again "
                                     "over another deck's results; run it again")
        record = RunRecord(name=meta["name"], status=status, source="deck",
                           reason=None if status == "complete" else (err or f"{len(stages)} of {n_stages} stages finished"),
                           spec=meta["spec"], seed=meta["spec"]["sample"]["seed"], plan=meta["plan"],
                           stages=stages, versions=meta.get("versions", {}))
        if (run / "history.csv").exists():
            record.summary = summarise(run, record.to_dict())
        out.append(record.write(run))
    return out


def run_deck(folder, np: int = 1, timeout: Optional[float] = None, deck: str = DECK,
             log: str = "log.lammps") -> subprocess.CompletedProcess:
    """Run an exported deck with this environment's ``lmp`` (and ``mpirun`` for np > 1)."""
    from lammps_triax.lammps.mpi import lmp_executable, mpi_env, mpirun_executable
    cmd = [lmp_executable(), "-in", deck, "-log", log, "-screen", "none", "-nocite"]
    if np > 1:
        cmd = [mpirun_executable(), "-np", str(np)] + cmd
    return subprocess.run(cmd, cwd=folder, env=mpi_env(), capture_output=True, text=True, timeout=timeout)
