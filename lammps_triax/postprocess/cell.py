"""The cell of a frame: orthogonal or triclinic LAMMPS box (or the box between rigid walls).

LAMMPS writes a triclinic box in dump headers as bounding-box bounds plus the tilt factors
``xy xz yz``; the cell itself is (Howto_triclinic)

    xlo = xlo_bound − min(0, xy, xz, xy + xz),   xhi = xhi_bound − max(0, xy, xz, xy + xz)
    ylo = ylo_bound − min(0, yz),                 yhi = yhi_bound − max(0, yz)

with edge vectors a = (lx, 0, 0), b = (xy, ly, 0), c = (xz, yz, lz) (rows of ``H``), so a
point is r = lo + s·H with fractional coordinates s ∈ [0, 1)³ and the volume is V = lx ly lz.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Cell:
    """Parallelepiped lo + s·H, s ∈ [0, 1]³; ``periodic`` per axis (dump boundary flags ``pp``)."""

    lo: tuple[float, float, float]
    lengths: tuple[float, float, float]          # lx, ly, lz
    tilt: tuple[float, float, float] = (0.0, 0.0, 0.0)   # xy, xz, yz
    periodic: tuple[bool, bool, bool] = (True, True, True)

    @classmethod
    def from_dump_header(cls, item_line: str, bound_lines) -> "Cell":
        """From ``ITEM: BOX BOUNDS [xy xz yz] pp pp pp`` and the three bound lines that follow."""
        words = item_line.split()[3:]
        triclinic = words[:3] == ["xy", "xz", "yz"]
        flags = words[3:] if triclinic else words
        periodic = tuple(f == "pp" for f in flags) if len(flags) == 3 else (True, True, True)
        rows = [[float(v) for v in line.split()] for line in bound_lines]
        if triclinic:
            (xlb, xhb, xy), (ylb, yhb, xz), (zlo, zhi, yz) = rows
            xlo = xlb - min(0.0, xy, xz, xy + xz)
            xhi = xhb - max(0.0, xy, xz, xy + xz)
            ylo = ylb - min(0.0, yz)
            yhi = yhb - max(0.0, yz)
            tilt = (xy, xz, yz)
        else:
            (xlo, xhi), (ylo, yhi), (zlo, zhi) = (r[:2] for r in rows)
            tilt = (0.0, 0.0, 0.0)
        return cls((xlo, ylo, zlo), (xhi - xlo, yhi - ylo, zhi - zlo), tilt, periodic)

    @classmethod
    def box(cls, lo, hi, periodic=(False, False, False)) -> "Cell":
        """An orthogonal box from its corners (e.g. the inner faces of rigid walls)."""
        lo = tuple(float(v) for v in lo)
        return cls(lo, tuple(float(h) - l for h, l in zip(hi, lo)), (0.0, 0.0, 0.0), tuple(periodic))

    @property
    def H(self) -> np.ndarray:
        """Edge vectors as rows: a = (lx, 0, 0), b = (xy, ly, 0), c = (xz, yz, lz)."""
        lx, ly, lz = self.lengths
        xy, xz, yz = self.tilt
        return np.array([[lx, 0.0, 0.0], [xy, ly, 0.0], [xz, yz, lz]])

    @property
    def volume(self) -> float:
        """V = lx ly lz (= det H)."""
        lx, ly, lz = self.lengths
        return lx * ly * lz

    @property
    def heights(self) -> np.ndarray:
        """Distance between each pair of opposite faces: h_k = V/|e_l × e_m| (= l_k when orthogonal)."""
        H = self.H
        return np.array([self.volume / np.linalg.norm(np.cross(H[(k + 1) % 3], H[(k + 2) % 3])) for k in range(3)])

    @property
    def is_triclinic(self) -> bool:
        return any(t != 0.0 for t in self.tilt)

    def fractional(self, positions, relative: bool = False) -> np.ndarray:
        """s = (r − lo)·H⁻¹ (``relative``: r is already measured from lo); periodic axes wrapped to [0, 1)."""
        r = np.asarray(positions, float)
        if not relative:
            r = r - np.asarray(self.lo)
        s = r @ np.linalg.inv(self.H)
        for k in range(3):
            if self.periodic[k]:
                s[:, k] -= np.floor(s[:, k])
        return s
