"""Figures of a run (PNG, stresses in kPa, strains in %), optionally with lab curves.

From history.csv (one line per stage; stages are told apart by their ``# stage i: label``
lines, so two stages of one kind stay two lines):

    q_eps_a.png      q – ε_a                  eps_v_eps_a.png  ε_v – ε_a
    q_p.png          q – p′ (stress path)     e_logp.png       e – log p′ (all stages)
    Z_eps_a.png      Z, Zm – ε_a              Z_p.png          Z – p′
    ru_N.png         r_u – N (cyclic stages)  eps_a_N.png      ε_a – N (cyclic stages)

N is the number of load cycles, continuous: the reversals of ``stage<i>_reversals.csv``
fall at N = ½, 1, 1½, …, linear in steps in between (cycle n holds legs 2n − 1 and 2n,
as in :mod:`lammps_triax.postprocess.cyclic`).  Lab curves (``lab=TMD8`` …, folder in the format of
``../shared/kfsdb``) are drawn dashed on the panels whose columns the lab test has.  With
``dumps=True`` and dumps in the run folder, ``fabric_eps_a.png`` adds the contact-normal
fabric anisotropy and the fraction of strong contacts from :mod:`lammps_triax.postprocess`.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import pandas as pd
from matplotlib.figure import Figure   # no pyplot: no global backend or figure state (notebooks keep theirs)

from lammps_triax.postprocess.run import history_with_stage_index

SHEAR_STAGES = ("drained", "undrained", "cyclic", "dss")
PREP_STAGES = ("compress", "equilibrate")
CYCLIC_STAGES = ("cyclic",)


@dataclass(frozen=True)
class Panel:
    x: str
    y: str
    xlabel: str
    ylabel: str
    name: str
    stages: tuple = SHEAR_STAGES
    logx: bool = False
    lab: bool = True


EPS_A = "axial strain ε_a [%]"
P = "mean effective stress p′ [kPa]"
PANELS = (
    Panel("eps_a", "q_kPa", EPS_A, "deviator stress q [kPa]", "q_eps_a.png"),
    Panel("eps_a", "eps_v", EPS_A, "volumetric strain ε_v [%] (contraction +)", "eps_v_eps_a.png"),
    Panel("p_kPa", "q_kPa", P, "deviator stress q [kPa]", "q_p.png"),
    Panel("eps_a", "Z", EPS_A, "coordination number Z (—), Zm (- -) [-]", "Z_eps_a.png", lab=False),
    Panel("p_kPa", "Z", P, "coordination number Z [-]", "Z_p.png", lab=False),
    Panel("p_kPa", "e", P, "void ratio e [-]", "e_logp.png", stages=PREP_STAGES + SHEAR_STAGES, logx=True),
)


def _scale(col: str) -> float:
    """Strains are fractions in history.csv and lab curves, % in figures."""
    return 100.0 if col.startswith("eps") else 1.0


def _lab_test(lab: Optional[str], lab_dir):
    if not lab:
        return None
    from lammps_triax.lab.kfsdb import LabDatabase
    return LabDatabase(lab_dir).load(lab)


def stage_blocks(h: pd.DataFrame):
    """(stage_index, label, rows) of each stage, in run order."""
    for idx, g in h.groupby("stage_index", sort=True):
        yield int(idx), str(g.stage.iloc[0]), g


def reversal_steps(run_dir: Path, stage_index: int) -> np.ndarray:
    """Steps of the load reversals of a cyclic stage (empty if the file is missing or empty)."""
    path = Path(run_dir) / f"stage{stage_index}_reversals.csv"
    if not path.exists():
        return np.array([], dtype=np.int64)
    rev = pd.read_csv(path)
    return rev.step.to_numpy(np.int64) if len(rev) else np.array([], dtype=np.int64)


def cyclic_states(run_dir: Path, stage_index: int, rows: pd.DataFrame) -> pd.DataFrame:
    """A cyclic stage's history rows and reversal states by step (:func:`lammps_triax.postprocess.cyclic.stage_states`,
    so the curves reach the amplitude at every reversal), with the cycle count ``N``."""
    from lammps_triax.postprocess.cyclic import MEASURES, read_reversals, stage_states
    path = Path(run_dir) / f"stage{stage_index}_reversals.csv"
    cols = ["step", "q_kPa", "p_kPa", "eps_a", "Z", "r_u"]
    rev = read_reversals(path) if path.exists() else pd.DataFrame(columns=cols)
    states = stage_states(rows, rev, MEASURES["cyclic"])
    return states.assign(N=cycle_number(states.step, int(rows.step.iloc[0]), rev.step.to_numpy(np.int64)))


def cycle_number(steps, start: int, reversals) -> np.ndarray:
    """Continuous cycle count N: 0 at the stage start, k/2 at the k-th reversal, linear in steps
    in between; after the last reversal at the pace of the last leg (of the stage start before any)."""
    steps = np.asarray(steps, float)
    knots = np.concatenate([[float(start)], np.asarray(reversals, float)])
    vals = 0.5 * np.arange(len(knots))
    if len(knots) == 1:
        leg = max(steps.max() - start, 1.0) if len(steps) else 1.0
        return 0.5 * (steps - start) / leg
    n = np.interp(steps, knots, vals)
    last = knots[-1] - knots[-2]
    after = steps > knots[-1]
    n[after] = vals[-1] + 0.5 * (steps[after] - knots[-1]) / last
    return n


def run_state_note(run_dir) -> str:
    """"" for a complete run; else what the figures must say: failed (reason), interrupted, running,
    or no record at all."""
    from lammps_triax.model.record import RunRecord, RunRecordError
    from lammps_triax.runs.folder import folder_status
    status = folder_status(run_dir)
    if status == "complete":
        return ""
    if status == "empty":
        return "no run.json: the run's status is unknown"
    try:
        reason = RunRecord.from_directory(run_dir).get("reason")
    except (OSError, RunRecordError):
        reason = None
    return f"run {status}" + (f": {reason}" if reason else ": the figures end where it stopped")


def check_plot_inputs(run_dir: Path, dumps: bool) -> pd.DataFrame:
    """What a figure needs, before any is drawn: a run folder with history rows (and dumps for
    ``dumps``); returns the history."""
    from lammps_triax.model.validation import SpecError
    if not (run_dir / "history.csv").is_file():
        raise SpecError(f"{run_dir} is not a run folder: no history.csv" if run_dir.is_dir()
                        else f"{run_dir} is a file, not a run folder" if run_dir.exists()
                        else f"run folder not found: {run_dir}")
    rows = [ln for ln in (run_dir / "history.csv").read_text(errors="replace").splitlines()
            if ln.strip() and not ln.startswith("#")]
    h = history_with_stage_index(run_dir) if len(rows) > 1 else ()
    if not len(h):
        raise SpecError(f"{run_dir / 'history.csv'} holds no rows (empty or header only): nothing to plot")
    if dumps:
        from lammps_triax.postprocess.run import stage_dumps
        if not stage_dumps(run_dir):
            raise SpecError(f"--dumps: {run_dir} has no dumps (dump.<stage>.atoms.lammpstrj and .contacts; "
                            "the program's output.dump_every writes them)")
    return h


def plot_run(run_dir, lab: Optional[str] = None, lab_dir=None, out=None, dumps: bool = False) -> list[Path]:
    """Write the figures of a run folder (see the module docstring); returns the PNG paths.

    A run that is not complete (failed, interrupted, running) says so on every figure (red, top)
    and in the PNG's Description; :func:`run_state_note` gives the same words to the terminal."""
    from lammps_triax.model.validation import SpecError
    run_dir = Path(run_dir)
    h = check_plot_inputs(run_dir, dumps)
    try:
        labt = _lab_test(lab, lab_dir)
    except (KeyError, FileNotFoundError) as exc:
        raise SpecError(f"--lab {lab}: {exc.args[0] if isinstance(exc, KeyError) else exc}") from None
    if dumps:
        from lammps_triax.postprocess.run import analyse_run
        fabric = analyse_run(run_dir, stages=SHEAR_STAGES)
        if not len(fabric):
            raise SpecError(f"--dumps: {run_dir} has no dumps of a shear stage ({', '.join(SHEAR_STAGES)})")
    note = run_state_note(run_dir)
    out = Path(out) if out else run_dir / "figures"
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []

    def new():
        fig = Figure(figsize=(5.2, 4))
        return fig, fig.subplots()

    def save(fig, name):
        p = out / name
        if note:
            fig.text(0.5, 0.995, note[:110], color="red", ha="center", va="top", fontsize=7)
        fig.tight_layout(rect=(0, 0, 1, 0.96) if note else None)
        fig.savefig(p, dpi=120, metadata={"Description": note or "complete run"})
        paths.append(p)

    for panel in PANELS:
        blocks = [(i, lbl, g) for i, lbl, g in stage_blocks(h) if lbl in panel.stages]
        if panel.logx:
            blocks = [(i, lbl, g[g.p_kPa > 1.0]) for i, lbl, g in blocks]
        blocks = [b for b in blocks if len(b[2])]
        if not blocks:
            continue
        fig, ax = new()
        for i, lbl, g in blocks:
            line, = ax.plot(g[panel.x] * _scale(panel.x), g[panel.y] * _scale(panel.y), label=f"DEM {i}: {lbl}")
            if panel.y == "Z":
                ax.plot(g[panel.x] * _scale(panel.x), g.Zm, "--", color=line.get_color(), lw=0.8)
        c = labt.curve if labt is not None and panel.lab else None
        if c is not None and panel.x in c and panel.y in c and c[[panel.x, panel.y]].notna().all(axis=1).any():
            ax.plot(c[panel.x] * _scale(panel.x), c[panel.y] * _scale(panel.y), "k--", lw=1, label=f"lab {labt.id}")
        if panel.logx:
            ax.set_xscale("log")
        ax.set_xlabel(panel.xlabel)
        ax.set_ylabel(panel.ylabel)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
        save(fig, panel.name)

    cyclic = [(i, lbl, g) for i, lbl, g in stage_blocks(h) if lbl in CYCLIC_STAGES]
    for y, ylabel, name in (("r_u", "pore pressure ratio r_u = Δu/p′0 [-]", "ru_N.png"),
                            ("eps_a", EPS_A, "eps_a_N.png")):
        if not cyclic:
            break
        fig, ax = new()
        for i, lbl, g in cyclic:
            s = cyclic_states(run_dir, i, g)
            ax.plot(s.N, s[y] * _scale(y), label=f"DEM {i}: {lbl}")
        ax.set_xlabel("number of cycles N [-]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        save(fig, name)

    if dumps:
        fig, ax = new()
        for idx, g in fabric.groupby("stage_index"):
            ax.plot(g.eps_a * 100, g.fabric_ad, label=f"fabric a_d, stage {idx}")
            ax.plot(g.eps_a * 100, g.strong_fraction, "--", label=f"strong contacts, stage {idx}")
        ax.set_xlabel(EPS_A)
        ax.set_ylabel("fabric anisotropy a_d, strong-contact fraction [-]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        save(fig, "fabric_eps_a.png")
    return paths
