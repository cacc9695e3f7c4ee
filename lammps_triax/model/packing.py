"""A sample that starts from an existing packing file (``sample.packing = "path"``) instead of a cloud.

Two layouts are read (lengths in m):

* **CSV** (``.csv``): one sphere per row, columns ``x,y,z,radius`` and optionally ``type``
  (a header row names them, in any order).  The box is given in a comment line before the
  header, ``# box: xlo xhi ylo yhi zlo zhi`` (or ``# box: Lx Ly Lz``, lower corner at 0), or, if
  there is none, in a side file ``<file>.box`` holding the same six (or three) numbers::

      # lammps_triax packing (written by YADE)
      # box: 0 0.0523 0 0.0523 0 0.0523
      x,y,z,radius
      0.01203,0.00412,0.03316,0.00490
      ...

* **LAMMPS data file** (any other name): ``atom_style sphere`` (``Atoms # sphere``: id type
  diameter density x y z [ix iy iz]), box from the ``xlo xhi`` … lines; the density column and
  any Velocities section are ignored (the sample's ``material.density`` holds, at rest).

The box is the periodic cell (``sample.boundary = "periodic"``; centres are wrapped into it) or
the walls' box (``"walls"``; every sphere must lie inside it).  The packing is moved so that its
box starts at 0.  Spheres of equal radius (to 1e-9 relative) form one size class, i.e. one atom
type, since the contact coefficients are per type pair (a ``type`` column must agree with that).
``sample.n`` is taken from the file; the contact history starts at zero (no contacts carried).
The time step, the inertial number and the walls' inner cutoff use ``grading.d50 × scale`` as
for a generated cloud: the run warns when the packing's own d50 (by mass) differs by > 5 %.
"""
from __future__ import annotations

import functools
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lammps_triax.model.psd import SizeClasses
from lammps_triax.model.validation import SpecError

#: spheres whose radii differ by less than this (relative) are one size class
RADIUS_RTOL = 1e-9
#: most size classes (atom types) a packing may have: rigid walls need one group per class
MAX_CLASSES = 30
_BOX = re.compile(r"^#\s*box\s*[:=]\s*(.*)$", re.I)


@dataclass(frozen=True)
class Packing:
    """Spheres in a box whose lower corner is at 0, grouped into size classes."""

    source: str
    L: np.ndarray          # (3,) box lengths, m
    x: np.ndarray          # (N, 3) centres in [0, L)
    radius: np.ndarray     # (N,) radii as in the file
    types: np.ndarray      # (N,) size class (atom type, 1-based) of each sphere
    classes: SizeClasses   # one diameter per class, ascending

    @property
    def n(self) -> int:
        return len(self.radius)

    @property
    def diameters(self) -> np.ndarray:
        """Per sphere: its class diameter (the contact coefficients' radius)."""
        return self.classes.diameters[self.types - 1]

    def void_ratio(self) -> float:
        """e = V_box / V_s − 1 with the class diameters."""
        return float(np.prod(self.L) / self.classes.solid_volume() - 1)


def _err(path, msg: str) -> SpecError:
    return SpecError(f"sample.packing = '{path}': {msg}")


def _box(path, nums) -> tuple[np.ndarray, np.ndarray]:
    try:
        v = [float(t) for t in nums]
    except ValueError:
        raise _err(path, f"box values {' '.join(nums)!r} are not numbers") from None
    if len(v) == 3:
        lo, hi = np.zeros(3), np.array(v)
    elif len(v) == 6:
        lo, hi = np.array(v[0::2]), np.array(v[1::2])
    else:
        raise _err(path, f"the box needs 6 numbers (xlo xhi ylo yhi zlo zhi) or 3 (Lx Ly Lz), got {len(v)}")
    if not (hi > lo).all():
        raise _err(path, f"box hi must exceed lo on every axis (lo {lo.tolist()}, hi {hi.tolist()})")
    return lo, hi


def _read_csv(path: Path):
    lines = path.read_text().splitlines()
    box, body = None, []
    for ln in lines:
        m = _BOX.match(ln.strip())
        if m:
            box = _box(path, m.group(1).replace(",", " ").split())
        elif ln.strip() and not ln.lstrip().startswith("#"):
            body.append(ln)
    if box is None:
        side = Path(str(path) + ".box")
        if not side.is_file():
            raise _err(path, f"no box: add a line '# box: xlo xhi ylo yhi zlo zhi' or a side file {side.name}")
        box = _box(path, side.read_text().replace(",", " ").split())
    if not body:
        raise _err(path, "no header row and no spheres")
    cols = [c.strip() for c in body[0].split(",")]
    need = ("x", "y", "z", "radius")
    if any(c not in cols for c in need):
        raise _err(path, f"the header row must name the columns x,y,z,radius[,type]; got {','.join(cols)}")
    try:
        data = np.array([[float(v) for v in ln.split(",")] for ln in body[1:]], float).reshape(-1, len(cols))
    except ValueError as exc:
        raise _err(path, f"a row is not {len(cols)} numbers ({exc})") from None
    col = {c: data[:, k] for k, c in enumerate(cols)}
    types = col["type"].astype(int) if "type" in col else None
    return box, np.column_stack([col["x"], col["y"], col["z"]]), col["radius"], types


def _read_data(path: Path):
    text = path.read_text().splitlines()
    lo, hi = np.zeros(3), np.zeros(3)
    seen = set()
    n_atoms = None
    atoms_at = None
    for k, ln in enumerate(text):
        s = ln.split("#")[0].split()
        if len(s) == 4 and s[2:] in (["xlo", "xhi"], ["ylo", "yhi"], ["zlo", "zhi"]):
            a = "xyz".index(s[2][0])
            lo[a], hi[a] = float(s[0]), float(s[1])
            seen.add(a)
        elif len(s) == 2 and s[1] == "atoms":
            n_atoms = int(s[0])
        elif s and s[0] == "Atoms":
            style = ln.split("#")[1].strip() if "#" in ln else "sphere"
            if style != "sphere":
                raise _err(path, f"Atoms section of style '{style}': only atom_style sphere "
                                 "(id type diameter density x y z) is read")
            atoms_at = k
            break
    if len(seen) < 3 or n_atoms is None or atoms_at is None:
        raise _err(path, "not a LAMMPS data file with 'N atoms', the xlo/ylo/zlo lines and an Atoms section "
                         "(or name a CSV packing *.csv)")
    rows = []
    for ln in text[atoms_at + 1:]:
        s = ln.split("#")[0].split()
        if not s:
            if rows:
                break
            continue
        if not s[0].lstrip("-").isdigit():
            break
        rows.append([float(v) for v in s[:7]])
    if len(rows) != n_atoms:
        raise _err(path, f"the header says {n_atoms} atoms, the Atoms section holds {len(rows)}")
    a = np.array(rows)
    box = _box(path, [str(v) for pair in zip(lo, hi) for v in pair])
    return box, a[:, 4:7], 0.5 * a[:, 2], a[:, 1].astype(int)


def _classes(path, radius: np.ndarray, types) -> tuple[np.ndarray, SizeClasses]:
    order = np.argsort(radius, kind="stable")
    rs = radius[order]
    new = np.concatenate([[True], rs[1:] > rs[:-1] * (1 + RADIUS_RTOL)])
    cls_sorted = np.cumsum(new)                      # 1-based class of each sorted sphere
    t = np.empty(len(radius), int)
    t[order] = cls_sorted
    diam = 2 * rs[new]
    if len(diam) > MAX_CLASSES:
        raise _err(path, f"{len(diam)} distinct radii: at most {MAX_CLASSES} size classes (one atom type each); "
                         "round the radii to fewer classes")
    if types is not None:
        pairs = set(zip(types.tolist(), t.tolist()))
        if len({a for a, _ in pairs}) != len(pairs) or len({b for _, b in pairs}) != len(pairs):
            raise _err(path, "the type column does not match the radii (one radius per type, one type per radius)")
    return t, SizeClasses(diam, np.bincount(t, minlength=len(diam) + 1)[1:])


@functools.lru_cache(maxsize=16)
def _read(path: str, mtime: float, periodic: bool) -> Packing:
    p = Path(path)
    box, x, r, types = _read_csv(p) if p.suffix.lower() == ".csv" else _read_data(p)
    lo, hi = box
    if len(r) < 2:
        raise _err(path, f"{len(r)} sphere(s): a sample needs at least 2")
    if not (np.isfinite(x).all() and np.isfinite(r).all()) or (r <= 0).any():
        raise _err(path, "positions must be finite and every radius positive")
    L = hi - lo
    x = x - lo
    if periodic:
        x = np.mod(x, L)
    else:
        out = ((x < 0) | (x > L)).any(axis=1)
        if out.any():
            raise _err(path, f"{int(out.sum())} sphere centre(s) outside the walls' box (first: sphere {int(np.argmax(out)) + 1})")
    t, classes = _classes(path, r, types)
    return Packing(str(p), L, x, r, t, classes)


def read_packing(path, periodic: bool = True) -> Packing:
    """The packing in ``path`` (CSV or LAMMPS data file, see the module docstring); SpecError if unreadable."""
    p = Path(path)
    if not p.is_file():
        raise _err(path, "no such file")
    return _read(str(p.resolve()), os.path.getmtime(p), bool(periodic))


def write_packing_csv(path, x, radius, L, title: str = "lammps_triax packing") -> Path:
    """Write the documented CSV layout (box lower corner at 0)."""
    from lammps_triax.io import atomic_write_text
    rows = [f"# {title}", "# box: " + " ".join(f"0 {float(v)!r}" for v in L), "x,y,z,radius"]
    rows += [",".join(repr(float(v)) for v in (*xi, ri)) for xi, ri in zip(np.asarray(x, float), radius)]
    atomic_write_text(path, "\n".join(rows) + "\n")
    return Path(path)
