"""``lammps-triax report RUN_FOLDERS... --out DIR``: the study's figure set and claim table from run folders.

:mod:`.runs` reads the folders, :mod:`.figures` draws the figures (by kind, and the study's Figures
4.1–4.13), :mod:`.measures` holds the numbers that test a statement, :mod:`.claims` the statements.
"""
from __future__ import annotations

from pathlib import Path

from lammps_triax.io import atomic_write_text
from lammps_triax.report.runs import ReportError, RunSet


def make_report(paths, out, lab_dir=None, say=print) -> dict:
    """The study's figures (``fig4_*.png``), figures by program and kind (``by_program/``) and claims.md
    for the runs in ``paths``; returns
    {"kind": [paths], "study": {number: (path, missing)}, "claims": path}."""
    from lammps_triax.report import claims as C
    from lammps_triax.report.figures import LabCurves, kind_figures, study_figures
    runs = RunSet.read(paths)
    for r in runs.incomplete():
        say(f"lammps-triax: warning: {r.key} is {r.status}"
            + (f" ({r.reason})" if r.reason else "") + ": drawn dotted and marked incomplete")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    labs = LabCurves(lab_dir)
    kind = kind_figures(runs, out / "by_program", labs)
    study = study_figures(runs, out, labs)
    claims_path = out / "claims.md"
    atomic_write_text(claims_path, C.markdown(C.claims(runs, labs), runs))
    return {"kind": kind, "study": study, "claims": claims_path}


__all__ = ["ReportError", "RunSet", "make_report"]
