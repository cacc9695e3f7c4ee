"""The study's figure set from run folders, with the matching KFS lab curves (PNG, kPa and %).

Two sets:

* by kind (:func:`kind_figures`), for any runs: one figure per program and shear kind —
  drained: q–ε_a, ε_v–ε_a; undrained: q–ε_a, p′–q, Z–ε_a, Z–p′; cyclic: p′–q, q–ε_a, Z–N;
* the study's Figures 4.1–4.13 (:data:`STUDY_FIGURES`, :func:`study_figures`), each from the
  thesis program runs the study's Tables 3.8–3.11 name (rigid walls for 3.8–3.10, periodic for 3.11).

DEM curves are solid, the lab test of the run's ``compare_with`` is dashed in the same colour;
labels name the test id and RD (DEM: against the DEM limits, lab: ID0 against e_min/e_max of
DIN 18126).  A run that is not complete is drawn dotted and its label says its status and reason.
N is the continuous cycle count of :func:`lammps_triax.report.plots.cycle_number`.
"""
from __future__ import annotations

import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from lammps_triax.report.plots import EPS_A, P, _scale, cyclic_states
from lammps_triax.report.runs import RunResult, RunSet

Q = "deviator stress q [kPa]"
EPS_V = "volumetric strain ε_v [%] (contraction +)"
Z = "coordination number Z [-]"
N = "number of cycles N [-]"
COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")


@dataclass(frozen=True)
class PanelSpec:
    x: str
    y: str
    xlabel: str
    ylabel: str
    title: str = ""
    xlim: Optional[tuple] = None
    ylim: Optional[tuple] = None


Q_EPS = PanelSpec("eps_a", "q_kPa", EPS_A, Q)
EV_EPS = PanelSpec("eps_a", "eps_v", EPS_A, EPS_V)
Q_P = PanelSpec("p_kPa", "q_kPa", P, Q)
Z_EPS = PanelSpec("eps_a", "Z", EPS_A, Z)
Z_P = PanelSpec("p_kPa", "Z", P, Z)
Z_N = PanelSpec("N", "Z", N, Z)
Z_Q = PanelSpec("q_kPa", "Z", Q, Z)

KIND_PANELS = {"drained": (Q_EPS, EV_EPS), "undrained": (Q_EPS, Q_P, Z_EPS, Z_P), "cyclic": (Q_P, Q_EPS, Z_N)}


class LabCurves:
    """KFS lab curves by test id, loaded once; None for an id the database does not hold."""

    def __init__(self, lab_dir=None):
        from lammps_triax.lab.kfsdb import LabDatabase, LabDataMissing
        try:
            self.db = LabDatabase(lab_dir)
        except LabDataMissing:
            self.db = None
        self._cache: dict = {}

    def get(self, test_id: Optional[str]):
        if not test_id or self.db is None:
            return None
        if test_id not in self._cache:
            try:
                self._cache[test_id] = self.db.load(test_id)
            except KeyError:
                self._cache[test_id] = None
        return self._cache[test_id]


def curve(run: RunResult) -> pd.DataFrame:
    """The first shear stage's rows; cyclic stages with their reversal states and N."""
    rows = run.shear
    if run.stage_kind == "cyclic" and len(rows):
        return cyclic_states(run.path, run.stage_index, rows)
    return rows


def _draw_panel(ax, spec: PanelSpec, entries, labs: LabCurves, thin=()):
    for k, run in enumerate(entries):
        c = COLOURS[k % len(COLOURS)]
        if run is None:
            continue
        h = curve(run)
        if spec.x in h and spec.y in h and len(h):
            ax.plot(h[spec.x] * _scale(spec.x), h[spec.y] * _scale(spec.y), "-" if run.complete else ":",
                    color=c, lw=1.5, label=run.label())
        lab = labs.get(run.compare_with)
        if lab is not None and spec.x in lab.curve and spec.y in lab.curve:
            lc = lab.curve[[spec.x, spec.y]].dropna()
            if len(lc):
                ax.plot(lc[spec.x] * _scale(spec.x), lc[spec.y] * _scale(spec.y), "--", color=c, lw=1.1,
                        label=f"lab {lab.id}, " + (f"RD {lab.ID0:.2f}" if np.isfinite(lab.ID0) else "RD not recorded"))
    for k, run in enumerate(thin):
        if run is None:
            continue
        h = curve(run)
        if spec.x in h and spec.y in h and len(h):
            ax.plot(h[spec.x] * _scale(spec.x), h[spec.y] * _scale(spec.y), "-." if run.complete else ":",
                    color=COLOURS[k % len(COLOURS)], lw=0.9, alpha=0.8,
                    label=run.label().replace("DEM ", f"DEM {run.boundary} "))
    ax.set_xlabel(spec.xlabel)
    ax.set_ylabel(spec.ylabel)
    if spec.xlim:
        ax.set_xlim(*spec.xlim)
    if spec.ylim:
        ax.set_ylim(*spec.ylim)
    if spec.title:
        ax.set_title(spec.title, loc="left", fontsize=10)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6.5)


def draw(panels: Sequence[PanelSpec], entries, labs: LabCurves, path: Path, suptitle: str = "",
         thin=(), note: str = "", per_panel: Optional[list] = None) -> Path:
    """One figure of ``panels`` side by side (two rows beyond three panels); ``per_panel``: a list of
    runs for each panel instead of ``entries`` for all."""
    n = len(panels)
    cols = n if n <= 3 else 2
    rows = int(np.ceil(n / cols))
    fig = Figure(figsize=(max(4.8 * cols, 6.4), 4.0 * rows + (0.5 if note else 0)))
    axes = np.atleast_1d(fig.subplots(rows, cols)).ravel()
    for k, (ax, spec) in enumerate(zip(axes, panels)):
        _draw_panel(ax, spec, per_panel[k] if per_panel else entries, labs, () if per_panel else thin)
    for ax in axes[n:]:
        ax.set_visible(False)
    w = fig.get_figwidth()                         # characters per inch at these font sizes: ~13 and ~19
    if suptitle:
        fig.suptitle(textwrap.fill(suptitle, int(13 * w)), fontsize=9.5)
    note = textwrap.fill(note, int(19 * w)) if note else ""
    if note:
        fig.text(0.01, 0.005, note, fontsize=6.5, va="bottom")
    fig.tight_layout(rect=(0, 0.025 * (1 + note.count("\n")) + 0.02 if note else 0, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def rate_note(runs) -> str:
    """'shear at I = 0.001 (0.887 /s), checked range' for the runs of a figure (one entry per distinct rate)."""
    seen = []
    for r in runs:
        if r is None:
            continue
        rt = r.rate
        if rt.get("rate") is None:
            continue
        text = (f"{r.stage_kind} at {rt['rate']:.3g} /s (I = {rt['I']:.2g}"
                + (", checked range" if rt.get("verified") else ", not rate-checked") + ")")
        if text not in seen:
            seen.append(text)
    return "; ".join(seen)


def resolution_note(runs) -> str:
    """Cyclic runs: history rows against load legs (few rows per leg draw straight lines between reversals)."""
    out = []
    for r in runs:
        if r is None or r.stage_kind != "cyclic":
            continue
        rev = r.path / f"stage{r.stage_index}_reversals.csv"
        steps = pd.read_csv(rev).step.to_numpy() if rev.is_file() else np.array([])
        if len(steps) > 1:
            every = r.spec.get("output", {}).get("history_every")
            out.append(f"{r.name}: a history row every {every} steps, a load leg ~{np.median(np.diff(steps)):.0f} steps")
    return ("between the reversal states (exact) the curves join history rows; " + "; ".join(out)) if out else ""


def kind_figures(runs: RunSet, out: Path, labs: LabCurves) -> list[Path]:
    """One figure per program and shear kind, every run of that program in it."""
    paths = []
    groups: dict = {}
    for r in runs.runs.values():
        if r.stage_kind:
            groups.setdefault((r.program, r.stage_kind), []).append(r)
    for (program, kind), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r.name)
        paths.append(draw(KIND_PANELS[kind], rs, labs, out / f"{program}_{kind}.png",
                          f"{program}: {kind} ({rs[0].boundary})", note=rate_note(rs)))
    return paths


# ------------------------------------------------------------------------------ the study's figures

DW, DP = "thesis_drained_walls", "thesis_drained"
UW, UP = "thesis_undrained_walls", "thesis_undrained_periodic"
CW = "thesis_cyclic_walls"
DENSITY_SERIES = ((UW, "TMU5_RD032"), (UW, "TMU2_RD062"), (UW, "TMU6_RD085"))
PRESSURE_SERIES = ((UW, "TMU2_RD062"), (UW, "TMU3_p300_RD062"), (UW, "TMU4_p400_RD062"))
PERIODIC_SERIES = ((UP, "TMU5_mu0176"), (UP, "TMU2_mu0105"), (UP, "TMU6_mu0035"))
DRAINED_SERIES = ((DW, "TMD8_RD055"), (DW, "TMD13_RD062"), (DW, "TMD23_RD094"))
CYCLIC_SERIES = ((CW, "TCUI7_RD032"), (CW, "TCUI7_RD047"), (CW, "TCUI7_RD068"))


@dataclass(frozen=True)
class StudyFigure:
    number: str
    caption: str                      # what the study's figure shows (our words)
    runs: tuple                       # (program, run) drawn with their lab curves
    panels: tuple
    thin: tuple = ()                  # (program, run) drawn thin for comparison (no lab curve)
    note: str = ""
    split: bool = False               # panel (A): runs, panel (B): thin, each with its lab curves

    @property
    def file(self) -> str:
        return f"fig{self.number.replace('.', '_')}.png"


def _zoom(p: PanelSpec, title: str, xlim, ylim) -> PanelSpec:
    return PanelSpec(p.x, p.y, p.xlabel, p.ylabel, title, xlim, ylim)


def _t(p: PanelSpec, title: str) -> PanelSpec:
    return PanelSpec(p.x, p.y, p.xlabel, p.ylabel, title, p.xlim, p.ylim)


NO_TCUI7 = "lab test TCUI7 (Table 3.10) is not in the KFS database folder: no lab curve"
STUDY_FIGURES = (
    StudyFigure("4.1", "volumetric strain, drained, three densities (Table 3.8, rigid walls)", DRAINED_SERIES,
                (_t(EV_EPS, "(A) rigid walls, Table 3.8"), _t(EV_EPS, "(B) periodic cell, same lab tests")),
                thin=((DP, "TMD8_RD055"), (DP, "TMD13_RD062"), (DP, "TMD23_RD094")), split=True),
    StudyFigure("4.2", "stress-strain, drained, three densities (Table 3.8, rigid walls)", DRAINED_SERIES,
                (_t(Q_EPS, "(A) rigid walls, Table 3.8"), _t(Q_EPS, "(B) periodic cell, same lab tests")),
                thin=((DP, "TMD8_RD055"), (DP, "TMD13_RD062"), (DP, "TMD23_RD094")), split=True),
    StudyFigure("4.3", "stress-strain, undrained, three densities (Table 3.9, rigid walls)", DENSITY_SERIES,
                (_t(Q_EPS, "(A)"), _zoom(Q_EPS, "(B) zoom", (0, 2), (0, 400)))),
    StudyFigure("4.4", "stress path, undrained, three densities (Table 3.9, rigid walls)", DENSITY_SERIES,
                (_t(Q_P, "(A)"), _zoom(Q_P, "(B) zoom", (0, 300), (0, 300)))),
    StudyFigure("4.5", "coordination number, undrained, three densities (rigid walls)", DENSITY_SERIES,
                (_t(Z_EPS, "(A) against axial strain"), _t(Z_P, "(B) against mean pressure"))),
    StudyFigure("4.6", "stress-strain, undrained, p′0 = 200/300/400 kPa (rigid walls)", PRESSURE_SERIES,
                (Q_EPS,)),
    StudyFigure("4.7", "stress path, undrained, p′0 = 200/300/400 kPa (rigid walls)", PRESSURE_SERIES, (Q_P,)),
    StudyFigure("4.8", "coordination number, undrained, p′0 = 200/300/400 kPa (rigid walls)", PRESSURE_SERIES,
                (_t(Z_EPS, "(A) against axial strain"), _t(Z_P, "(B) against mean pressure"))),
    StudyFigure("4.9", "stress-strain, undrained, periodic cell at the walls' μ_prep (Table 3.11), walls thin",
                PERIODIC_SERIES, (Q_EPS,), thin=DENSITY_SERIES),
    StudyFigure("4.10", "stress path, undrained, periodic cell (Table 3.11), walls thin", PERIODIC_SERIES, (Q_P,),
                thin=DENSITY_SERIES),
    StudyFigure("4.11", "stress path, undrained cyclic, q_amp 60 kPa (Table 3.10, rigid walls); study: RD 0.32",
                CYCLIC_SERIES, (Q_P,), note=NO_TCUI7),
    StudyFigure("4.12", "stress-strain, undrained cyclic (Table 3.10, rigid walls); study: RD 0.32", CYCLIC_SERIES,
                (Q_EPS,), note=NO_TCUI7),
    StudyFigure("4.13", "coordination number, undrained cyclic (rigid walls): against N (A) and q (B)",
                CYCLIC_SERIES, (_t(Z_N, "(A) against the number of cycles"), _t(Z_Q, "(B) against q")),
                note=NO_TCUI7),
)


def study_figures(runs: RunSet, out: Path, labs: LabCurves, figures=STUDY_FIGURES) -> dict:
    """Figures 4.1–4.13 from the thesis programs' runs; {number: (path or None, missing run keys)}.

    A figure whose runs are all missing is not drawn; missing runs are named on the figure.
    ``split`` figures draw ``runs`` in panel (A) and ``thin`` in panel (B), both with lab curves."""
    done = {}
    for f in figures:
        entries = [runs.get(*k) for k in f.runs]
        thin = [runs.get(*k) for k in f.thin]
        missing = [f"{p}/{n}" for (p, n), r in zip(f.runs + f.thin, entries + thin) if r is None]
        if all(r is None for r in entries + thin):
            done[f.number] = (None, missing)
            continue
        note = "; ".join(x for x in (f.note, rate_note(entries + thin), resolution_note(entries),
                                     ("missing: " + ", ".join(missing)) if missing else "") if x)
        path = draw(f.panels, entries, labs, out / f.file, f"Figure {f.number}: {f.caption}", thin=thin, note=note,
                    per_panel=[entries, thin] if f.split else None)
        done[f.number] = (path, missing)
    return done
