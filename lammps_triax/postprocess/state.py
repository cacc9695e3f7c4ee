"""The state of the sample frame by frame from a stage's dumps, as an MDAnalysis analysis.

:class:`SampleState` iterates the per-atom trajectory (MDAnalysis ``AnalysisBase``:
``_prepare`` / ``_single_frame`` / ``_conclude``), takes the contact frame of the same step
and evaluates the measures of :mod:`lammps_triax.postprocess.measures`; ``results.df`` is a
DataFrame with one row per frame (stresses in kPa, strains as fractions, like history.csv).
Only one frame of each dump is in memory at a time.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
from MDAnalysis.analysis.base import AnalysisBase

from lammps_triax.model.invariants import axial_strain, deviator_stress, mean_stress, void_ratio, volumetric_strain
from lammps_triax.postprocess.subvolume import inner_box, sphere_box_volume, sphere_volume
from lammps_triax.postprocess import measures as M
from lammps_triax.postprocess.cell import Cell
from lammps_triax.postprocess.readers import DumpTable, positions

#: column order of ``SampleState.results.df`` (the ``*_wall_kPa`` ones: wall runs only)
COLUMNS = ("step", "time_s", "eps_a", "eps_v", "V", "e", "e_inner", "p_kPa", "q_kPa", "sxx_kPa", "syy_kPa",
           "szz_kPa", "sxy_kPa", "sxz_kPa", "syz_kPa", "Z", "Zm", "Z_inner", "C", "N0", "N1", "n_inner",
           "C_wall", "p_wall_kPa", "q_wall_kPa", "sxx_wall_kPa", "syy_wall_kPa", "szz_wall_kPa",
           "fabric_xx", "fabric_yy", "fabric_zz", "fabric_ad", "fabric_az", "strong_fraction", "fn_mean_N")


class SampleState(AnalysisBase):
    """Love–Weber stress, p′, q, Z, Zm, Z_inner, e, e_inner, fabric and strong contacts per frame.

    ``sxy/sxz/syz_kPa`` are the symmetric part of σ; LAMMPS' pressure tensor (and the DSS shear
    stress τ = −P_xz of stage<i>_shear.csv) is the one-sided Σ l_i f_j / V, which differs from it by
    the antisymmetric part (3e-5 σv in a DSS test).  Z, Zm, fabric and strong contacts count the
    particle–particle contacts; wall contacts enter the stress only.

    Parameters
    ----------
    universe : MDAnalysis Universe of the per-atom dump (:func:`~.readers.open_atoms`)
    contacts : :class:`~.readers.DumpTable` of the stage's contact dump
    margin : distance (m) of the inner box from every face of the cell (the walls' box in wall
        runs): Z_inner counts the particles whose centre lies in it, e_inner = V_in/Vs,in − 1 with
        the exact sphere volumes inside it (:mod:`lammps_triax.postprocess.subvolume`).  0: the whole cell
        (history.csv's convention for periodic cells).  Orthogonal cells only; in a periodic cell
        a margin > 0 must be at least the largest radius (no periodic image reaches in).
    walls : :class:`~.walls.WallContacts` of a wall run: the walls' box is then the cell (stresses
        and void ratios refer to it), wall contacts join the Love–Weber sum, and the boundary
        stresses from the wall forces are reported as ``*_wall_kPa``
    """

    def __init__(self, universe, contacts: DumpTable, margin: float = 0.0, walls=None, verbose: bool = False):
        super().__init__(universe.trajectory, verbose=verbose)
        self.universe = universe
        self.contacts = contacts
        self.margin = float(margin)
        self.walls = walls

    def _cell(self, ts) -> Cell:
        return self.walls.cell(ts.data["step"]) if self.walls is not None else ts.data["cell"]

    def _prepare(self):
        self._ids = np.asarray(self.universe.atoms.ids)
        if np.any(np.diff(self._ids) <= 0):
            raise ValueError("atom ids must be unique and sorted (dump_modify sort id)")
        ts0 = self._trajectory[0]                      # the stage's reference: its first frame
        cell0 = self._cell(ts0)
        self._H0, self._V0 = cell0.lengths[2], cell0.volume
        radii = np.asarray(ts0.data["radius"], float)
        self._Vs = float(sphere_volume(radii).sum())
        if self.margin > 0.0 and cell0.is_triclinic:
            raise ValueError("an inner sub-volume (margin > 0) needs an orthogonal cell")
        if any(cell0.periodic) and 0.0 < self.margin < radii.max():
            raise ValueError(f"margin {self.margin:.4g} m is below the largest radius {radii.max():.4g} m: "
                             "periodic images would reach into the inner sub-volume")
        self._rows = []

    def _single_frame(self):
        ts = self._ts
        step = int(ts.data["step"])
        cell = self._cell(ts)
        data = self.contacts.at_step(step).data
        radii = np.asarray(ts.data["radius"], float)
        fn = data[["fnx", "fny", "fnz"]].to_numpy(float)
        ft = data[["ftx", "fty", "ftz"]].to_numpy(float)
        l = data[["bx", "by", "bz"]].to_numpy(float)
        forces, branches = fn + ft, l
        row = {"C_wall": 0}
        if self.walls is not None:
            fw, lw = self.walls.contacts(step)
            forces, branches = np.vstack([forces, fw]), np.vstack([branches, lw])
            sb = self.walls.stress(step)
            row.update(C_wall=len(fw), sxx_wall_kPa=sb[0] / 1e3, syy_wall_kPa=sb[1] / 1e3, szz_wall_kPa=sb[2] / 1e3,
                       p_wall_kPa=float(mean_stress(*sb)) / 1e3, q_wall_kPa=float(deviator_stress(*sb)) / 1e3)
        V = cell.volume
        sig = M.love_weber_stress(forces, branches, V)
        sym = 0.5 * (sig + sig.T)
        counts = M.contact_counts(data["id1"].to_numpy(), data["id2"].to_numpy(), self._ids)
        if self.margin > 0.0:
            pos = np.asarray(cell.lo) + cell.fractional(positions(ts)) @ cell.H   # wrapped into a periodic cell
            lo, hi = inner_box(cell.lo, np.asarray(cell.lo) + np.asarray(cell.lengths), self.margin)
            inside = np.all((pos > lo) & (pos < hi), axis=1)
            V_in = float(np.prod(hi - lo))
            Vs_in = float(sphere_box_volume(pos, radii, lo, hi).sum())
        else:
            inside, V_in, Vs_in = np.ones(len(radii), bool), V, self._Vs
        phi = M.fabric_tensor(l)
        a_d, a_z = M.fabric_anisotropy(phi)
        fnorm = np.linalg.norm(fn, axis=1)
        row.update({
            "step": step, "time_s": float(ts.time),
            "eps_a": float(axial_strain(self._H0, cell.lengths[2])), "eps_v": float(volumetric_strain(self._V0, V)),
            "V": V, "e": float(void_ratio(V, self._Vs)),
            "e_inner": float(void_ratio(V_in, Vs_in)) if Vs_in > 0 else math.nan,
            "p_kPa": float(mean_stress(sig[0, 0], sig[1, 1], sig[2, 2])) / 1e3,
            "q_kPa": float(deviator_stress(sig[0, 0], sig[1, 1], sig[2, 2])) / 1e3,
            "sxx_kPa": sig[0, 0] / 1e3, "syy_kPa": sig[1, 1] / 1e3, "szz_kPa": sig[2, 2] / 1e3,
            "sxy_kPa": sym[0, 1] / 1e3, "sxz_kPa": sym[0, 2] / 1e3, "syz_kPa": sym[1, 2] / 1e3,
            "Z": M.coordination_number(counts), "Zm": M.mechanical_coordination_number(counts),
            "Z_inner": M.inner_coordination_number(counts, inside),
            "C": len(data), "N0": int(np.sum(counts == 0)), "N1": int(np.sum(counts == 1)), "n_inner": int(inside.sum()),
            "fabric_xx": phi[0, 0], "fabric_yy": phi[1, 1], "fabric_zz": phi[2, 2], "fabric_ad": a_d, "fabric_az": a_z,
            "strong_fraction": M.strong_contact_fraction(fnorm),
            "fn_mean_N": float(fnorm.mean()) if len(fnorm) else math.nan,
        })
        self._rows.append(row)

    def _conclude(self):
        cols = [c for c in COLUMNS if self.walls is not None or "_wall_" not in c]
        self.results.df = pd.DataFrame(self._rows, columns=cols)
