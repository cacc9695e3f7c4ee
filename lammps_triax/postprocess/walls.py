"""Particle–wall contacts of rigid-wall runs (``sample.boundary = "walls"``).

Two files per stage, written by the ``dumps`` macro (``templates/macros.j2``):

* ``dump.<i>_<label>.walls``: the spheres touching a wall, ``id x y z`` and, for each of the six
  walls xlo … zhi, ``fx_<wall> fy_<wall> fz_<wall>``, the force of that wall on the sphere;
* ``dump.<i>_<label>.wallbox``: ``step xlo xhi ylo yhi zlo zhi``, the walls' positions at the
  same steps (before the wall servos move them at the end of the step, as history.csv sees them).

Walls are planes, so the contact point is the sphere centre projected on the wall and the
branch vector of a wall contact is l = x_p − x_c = e_k (x_p,k − X_wall) (k the wall's axis).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from lammps_triax.postprocess.cell import Cell
from lammps_triax.postprocess.readers import DumpTable

WALLS = ("xlo", "xhi", "ylo", "yhi", "zlo", "zhi")


def boundary_stress(f_lo, f_hi, area) -> float:
    """σ_kk = (F_lo,k − F_hi,k)/(2 A_k): the mean force of the two walls of axis k on the spheres
    along k over the face area (compression positive; templates/boundary_walls.j2 uses the same)."""
    return (f_lo - f_hi) / (2.0 * area)


class WallContacts:
    """The wall dumps of one stage: the walls' box, the wall contacts and the boundary stress per step."""

    def __init__(self, walls_path, wallbox_path):
        self.table = DumpTable(walls_path)
        box = pd.read_csv(wallbox_path, sep=r"\s+", comment="#")
        # a stage-start line may be printed twice (by 'print' and by 'fix print' at setup): same values
        self._box = box.drop_duplicates("step", keep="last").set_index("step")

    def cell(self, step: int, ts=None) -> Cell:
        """The walls' box at ``step`` (not periodic)."""
        try:
            b = self._box.loc[int(step)]
        except KeyError:
            raise KeyError(f"no walls' box at step {step}") from None
        return Cell.box((b.xlo, b.ylo, b.zlo), (b.xhi, b.yhi, b.zhi))

    def contacts(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """(forces on the spheres, branch vectors x_p − x_c), one row per touching (sphere, wall)."""
        d = self.table.at_step(step).data
        cell = self.cell(step)
        lo, hi = np.asarray(cell.lo), np.asarray(cell.lo) + np.asarray(cell.lengths)
        x = d[["x", "y", "z"]].to_numpy(float)
        forces, branches = [], []
        for w in WALLS:
            k = "xyz".index(w[0])
            f = d[[f"fx_{w}", f"fy_{w}", f"fz_{w}"]].to_numpy(float)
            on = np.any(f != 0.0, axis=1)
            l = np.zeros((int(on.sum()), 3))
            l[:, k] = x[on, k] - (lo[k] if w.endswith("lo") else hi[k])
            forces.append(f[on])
            branches.append(l)
        return np.vstack(forces), np.vstack(branches)

    def stress(self, step: int) -> np.ndarray:
        """Diagonal boundary stresses (σxx, σyy, σzz) in Pa from the wall forces."""
        d = self.table.at_step(step).data
        L = np.asarray(self.cell(step).lengths)
        area = (L[1] * L[2], L[0] * L[2], L[0] * L[1])
        return np.array([boundary_stress(d[f"f{ax}_{ax}lo"].sum(), d[f"f{ax}_{ax}hi"].sum(), area[k])
                         for k, ax in enumerate("xyz")])


def wall_contacts(stem: Path):
    """WallContacts of a stage's dump stem (``.../dump.<i>_<label>``), None without wall dumps."""
    walls, box = Path(f"{stem}.walls"), Path(f"{stem}.wallbox")
    return WallContacts(walls, box) if walls.exists() and box.exists() else None
