"""A run folder's dumps, stage by stage, and their comparison with ``history.csv``.

``analyse_run(run_dir)`` runs :class:`~.state.SampleState` on every stage that has dumps and
returns one DataFrame (columns of :data:`~.state.COLUMNS` plus ``stage_index`` and ``stage``).

When the analysis and the history see the same configuration
------------------------------------------------------------
A history row at step N is printed by ``fix print`` at the end of step N, before ``fix
deform`` (defined after it) changes the periodic cell in the same end-of-step (with
``remap x`` it also maps the particles affinely); the dumps are written after all end-of-step
fixes, and their contact forces are recomputed then (``compute pair/local`` →
``pair->single``) for the changed cell, while the row's stress is the pair virial of step N's
forces.  So in a periodic run a dump frame and a history row of the same step describe the
same configuration only where no deformation step lies between them: the first frame of
every stage, written at the setup of the stage's first ``run`` together with the stage's
first history row.  Every other frame is one deformation step (ε̇·Δt) ahead of its row:
eps_a differs by exactly ε̇·Δt.  How much that shows depends on ``numerics.remap`` (measured
on 200 spheres at ε̇ = 0.5 /s): with ``"affine"`` or ``"v"`` only the cell moves at the end of
a step (the particles and the periodic images the contacts see stay), so the dumped contacts
are exactly those of the row and only the volume is one step ahead — constant-volume stages
(undrained, cyclic) agree to 1e-9 on every frame, drained ones to the volume step (σ and e
within 5e-6); with ``"x"`` the particles are remapped too and p′, σzz differed by up to 1e-4,
Z by one contact in a few rows.  Wall runs move no particle at the
end of a step and print the walls' box before the wall servos move it, so there every frame
is the configuration of its row.  :func:`compare_with_history` marks the frames with
``same_configuration``.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import pandas as pd

from lammps_triax.model.record import RunRecord, RunRecordError
from lammps_triax.postprocess.readers import open_atoms, open_contacts

_DUMP_RE = re.compile(r"^dump\.(\d+)_(.+)\.atoms\.lammpstrj$")
_STAGE_RE = re.compile(r"^#\s*stage\s+(\d+)\s*:\s*(\S+)")


@dataclass(frozen=True)
class StageDumps:
    """The dump files of one stage (``stem`` + ``.atoms.lammpstrj``, ``.contacts``, and in wall runs
    ``.walls`` and ``.wallbox``)."""

    index: int
    label: str
    stem: Path

    @property
    def atoms(self) -> Path:
        return Path(f"{self.stem}.atoms.lammpstrj")

    @property
    def contacts(self) -> Path:
        return Path(f"{self.stem}.contacts")


def stage_dumps(run_dir) -> list[StageDumps]:
    """Stages of a run folder that have both dumps, in stage order."""
    run_dir = Path(run_dir)
    out = []
    for p in run_dir.iterdir():
        m = _DUMP_RE.match(p.name)
        if m and (run_dir / f"dump.{m.group(1)}_{m.group(2)}.contacts").exists():
            out.append(StageDumps(int(m.group(1)), m.group(2), run_dir / f"dump.{m.group(1)}_{m.group(2)}"))
    return sorted(out, key=lambda s: s.index)


def run_record(run_dir) -> dict:
    """The run folder's record as a dict ({} where it has none or it cannot be read: the dumps are
    then analysed in steps, with the whole cell)."""
    try:
        return RunRecord.from_directory(run_dir).to_dict()
    except (OSError, RunRecordError):
        return {}


def time_step(record: dict) -> float:
    """Δt (s) from a run record (1.0 when missing, so that time is in steps)."""
    return float(record.get("plan", {}).get("dt_s", 1.0))


def inner_margin(record: dict) -> float:
    """The margin history.csv uses for Z_inner / e_inner: the walls' inner cutoff (in d50) in
    wall runs, 0 (the whole cell) in periodic ones."""
    sample = record.get("spec", {}).get("sample", {})
    if sample.get("boundary") != "walls":
        return 0.0
    return float(sample.get("walls", {}).get("inner_cutoff", 2.0)) * float(record["plan"]["d50_dem_m"])


def analyse_stage(sd: StageDumps, dt: float = 1.0, margin: float = 0.0, start=None, stop=None, step=None,
                  verbose: bool = False) -> pd.DataFrame:
    """:class:`SampleState` of one stage (frames ``start:stop:step``) as a DataFrame."""
    from lammps_triax.postprocess.state import SampleState      # MDAnalysis' analysis module: imported only when analysing
    from lammps_triax.postprocess.walls import wall_contacts
    u = open_atoms(sd.atoms, dt=dt)
    try:
        ana = SampleState(u, open_contacts(sd.contacts), margin=margin, walls=wall_contacts(sd.stem), verbose=verbose)
        ana.run(start=start, stop=stop, step=step)
    finally:
        u.trajectory.close()
    df = ana.results.df
    df.insert(0, "stage", sd.label)
    df.insert(0, "stage_index", sd.index)
    return df


def analyse_run(run_dir, margin: Optional[float] = None, stages=None, step=None) -> pd.DataFrame:
    """All stages with dumps (or those whose label or index is in ``stages``), one DataFrame.

    ``margin`` (m) of the inner sub-volume: None takes history.csv's (:func:`inner_margin`).
    """
    run_dir = Path(run_dir)
    rec = run_record(run_dir)
    margin = inner_margin(rec) if margin is None else margin
    parts = [analyse_stage(sd, time_step(rec), margin, step=step) for sd in stage_dumps(run_dir)
             if stages is None or sd.label in stages or sd.index in stages]
    if not parts:
        raise FileNotFoundError(f"{run_dir}: no dumps (set output.dump_every in the program)")
    return pd.concat(parts, ignore_index=True)


def history_with_stage_index(path) -> pd.DataFrame:
    """history.csv with a ``stage_index`` column from its ``# stage i: label`` lines."""
    path = Path(path)
    if path.is_dir():
        path = path / "history.csv"
    header, rows, index = None, [], 0
    with open(path) as f:
        for line in f:
            line = line.rstrip("\n")
            if not line:
                continue
            m = _STAGE_RE.match(line)
            if m:
                index = int(m.group(1))
                continue
            if line.startswith("#"):
                continue
            if header is None:
                header = line.split(",")
                continue
            rows.append(line.split(",") + [index])
    df = pd.DataFrame(rows, columns=header + ["stage_index"])
    if len(df) and not (df.stage_index > 0).any():   # no '# stage' lines: a new stage at each label change
        df["stage_index"] = (df.stage != df.stage.shift()).cumsum()
    for c in df.columns:
        if c != "stage":
            df[c] = pd.to_numeric(df[c], errors="coerce")
    return df


COMPARED = ("p_kPa", "q_kPa", "sxx_kPa", "syy_kPa", "szz_kPa", "e", "eps_a", "eps_v", "Z", "Zm", "Z_inner")


def compare_with_history(analysis: pd.DataFrame, history: pd.DataFrame) -> pd.DataFrame:
    """Rows of both at the same (stage, step), with ``<col>_dump`` and ``<col>_hist`` columns.

    In wall runs history.csv's stresses are the walls' (boundary) stresses, so they are
    compared with the analysis' ``*_wall_kPa``; the Love–Weber ones stay as ``p_kPa_lw`` ...
    ``same_configuration`` is True for the first frame of each stage (see the module
    docstring); ``d_<col>`` is the difference dump − history, stresses relative to p′;
    ``dW_<col>`` the difference of σV (the virial, the contact forces' sum Σ f ⊗ l without the
    volume, which in periodic runs is one step ahead in the dump), relative to p′V.
    """
    a = analysis.copy()
    if "p_wall_kPa" in a:
        for c in ("p", "q", "sxx", "syy", "szz"):
            a[f"{c}_kPa_lw"] = a[f"{c}_kPa"]
            a[f"{c}_kPa"] = a[f"{c}_wall_kPa"]
    cols = [c for c in COMPARED if c in history and c in a]
    h = history[["stage_index", "step"] + cols].drop_duplicates(["stage_index", "step"], keep="first")
    m = a.merge(h, on=["stage_index", "step"], suffixes=("_dump", "_hist"))
    first = a.groupby("stage_index").step.min()
    m["same_configuration"] = m.step.to_numpy() == first.reindex(m.stage_index).to_numpy()
    scale = np.maximum(np.abs(m["p_kPa_hist"]), 1e-300)
    for c in cols:
        d = m[f"{c}_dump"] - m[f"{c}_hist"]
        m[f"d_{c}"] = d / scale if c.endswith("_kPa") else d
    # the same with the volume taken out: σV = Σ f ⊗ l, the contact forces' own sum (V of the row
    # from its e: V = (1 + e) Vs, Vs = V/(1 + e) of the frame)
    if "e_hist" in m:
        ratio = (1.0 + m["e_hist"]) / (1.0 + m["e_dump"])          # V_row / V_frame
        for c in ("p_kPa", "q_kPa", "sxx_kPa", "syy_kPa", "szz_kPa"):
            if f"{c}_hist" in m:
                m[f"dW_{c}"] = (m[f"{c}_dump"] - m[f"{c}_hist"] * ratio) / scale
    return m
