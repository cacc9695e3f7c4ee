"""Figures of a run (PNG, stresses in kPa, strains in %), optionally with lab curves."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .history import read_history  # noqa: E402

SHEAR_STAGES = ("drained", "undrained", "cyclic", "dss")


def _lab_curve(lab: Optional[str], lab_dir):
    if not lab:
        return None
    from .lab.kfsdb import LabDatabase
    return LabDatabase(lab_dir).load(lab)


def plot_run(run_dir, lab: Optional[str] = None, lab_dir=None, out=None) -> list[Path]:
    """Write the standard figures of a run folder; returns the PNG paths."""
    run_dir = Path(run_dir)
    out = Path(out) if out else run_dir / "figures"
    out.mkdir(parents=True, exist_ok=True)
    h = read_history(run_dir)
    shear = h[h.stage.isin(SHEAR_STAGES)]
    labt = _lab_curve(lab, lab_dir)
    paths = []

    def save(fig, name):
        p = out / name
        fig.tight_layout()
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(p)

    panels = [("eps_a", "q_kPa", "axial strain ε_a [%]", "deviator stress q [kPa]", "q_eps_a.png"),
              ("eps_a", "eps_v", "axial strain ε_a [%]", "volumetric strain ε_v [%] (contraction +)", "eps_v_eps_a.png"),
              ("p_kPa", "q_kPa", "mean effective stress p′ [kPa]", "deviator stress q [kPa]", "q_p.png"),
              ("eps_a", "Z", "axial strain ε_a [%]", "coordination number Z [-]", "Z_eps_a.png")]
    for x, y, xl, yl, name in panels:
        if shear.empty:
            break
        fig, ax = plt.subplots(figsize=(5, 4))
        for stage, g in shear.groupby("stage", sort=False):
            xs = g[x] * (100 if x.startswith("eps") else 1)
            ys = g[y] * (100 if y.startswith("eps") else 1)
            ax.plot(xs, ys, label=f"DEM {stage}")
        if labt is not None and x in labt.curve and y in labt.curve:
            c = labt.curve
            ax.plot(c[x] * (100 if x.startswith("eps") else 1), c[y] * (100 if y.startswith("eps") else 1),
                    "k--", label=f"lab {labt.id}")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
        ax.legend()
        save(fig, name)
    comp = h[h.stage.isin(("compress", "equilibrate"))]
    if not comp.empty and (comp.p_kPa > 0).any():
        fig, ax = plt.subplots(figsize=(5, 4))
        c = comp[comp.p_kPa > 1]
        ax.semilogx(c.p_kPa, c.e)
        ax.set_xlabel("mean effective stress p′ [kPa]")
        ax.set_ylabel("void ratio e [-]")
        ax.grid(alpha=0.3, which="both")
        save(fig, "e_logp.png")
    return paths
