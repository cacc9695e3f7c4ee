"""Streaming readers of the dumps a run writes (``templates/macros.j2``, macro ``dumps``).

* Per-atom trajectory ``dump.<i>_<label>.atoms.lammpstrj`` (``id type radius x y z vx vy vz
  omegax omegay omegaz fx fy fz``, sorted by id): MDAnalysis' LAMMPS dump reader, one frame in
  memory at a time.  :class:`CellDumpReader` adds the box exactly as written, tilt factors
  included, as ``ts.data["cell"]`` (MDAnalysis itself keeps only lengths and angles and
  shifts positions to the origin), and ``radius`` and ``omega*`` come as ``ts.data[...]``.
* Per-contact dumps ``dump.<i>_<label>.contacts`` (``dump local``: ``id1 id2 fnx fny fnz ftx fty
  ftz frx fry frz bx by bz``) and any other LAMMPS dump: :class:`DumpTable`, an index of frame
  offsets (step, row count, byte offset) built in one pass, then one frame at a time with
  pandas (``read_csv(..., nrows=rows)`` from the frame's offset).

Conventions of the contact rows (checked with two spheres, ``tests/test_analysis.py``):
``fn`` and ``ft`` are the normal and tangential force *on atom id1*, ``b = x(id1) − x(id2)``
(minimum image), ``fr`` the rolling pseudo-force (N; it exerts a torque, no force).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

import numpy as np
import pandas as pd

from lammps_triax.postprocess.cell import Cell

#: per-atom columns kept in ``ts.data`` (float64): those MDAnalysis does not parse, and x y z again
#: because MDAnalysis keeps positions as float32, shifted to the box's lo corner
ATOM_EXTRA_COLUMNS = ("radius", "x", "y", "z", "omegax", "omegay", "omegaz")
#: contact dump columns, as the dumps macro names them
CONTACT_COLUMNS = ("id1", "id2", "fnx", "fny", "fnz", "ftx", "fty", "ftz", "frx", "fry", "frz", "bx", "by", "bz")


def _reader_class():
    """MDAnalysis' DumpReader with the raw box kept (defined lazily: MDAnalysis is slow to import)."""
    global _CellDumpReader
    if _CellDumpReader is None:
        from MDAnalysis.coordinates.LAMMPS import DumpReader

        class CellDumpReader(DumpReader):
            """LAMMPS dump reader that also stores ``ts.data["cell"]`` (:class:`Cell`, tilt factors kept)."""

            format = "LAMMPSTRIAXDUMP"

            def _read_next_timestep(self):
                f = self._file
                cell = None
                if self.ts.frame + 1 < len(self):
                    pos = f.tell()
                    head = [f.readline() for _ in range(8)]
                    f.seek(pos)
                    cell = Cell.from_dump_header(head[4], head[5:8])
                ts = super()._read_next_timestep()
                ts.data["cell"] = cell
                return ts

        _CellDumpReader = CellDumpReader
    return _CellDumpReader


_CellDumpReader = None


def open_atoms(path, dt: float = 1.0):
    """MDAnalysis Universe of a per-atom dump; ``ts.data`` holds step, cell, radius, x, y, z, omega*.

    ``dt`` is the time step in s (``run.json`` plan.dt_s) so that ``ts.time`` is in s.
    ``ts.positions`` are float32 and measured from the cell's ``lo`` corner (MDAnalysis' choice);
    :func:`positions` gives the dumped coordinates in float64.
    """
    import MDAnalysis as mda
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*[Mm]ass.*")
        return mda.Universe(str(path), topology_format="LAMMPSDUMP", format=_reader_class(),
                            additional_columns=list(ATOM_EXTRA_COLUMNS), dt=dt, to_guess=())


def positions(ts) -> np.ndarray:
    """The frame's particle centres as dumped (float64, box coordinates), sorted by id."""
    return np.column_stack([ts.data["x"], ts.data["y"], ts.data["z"]])


@dataclass(frozen=True)
class DumpFrame:
    """One frame of a dump: its step, cell and rows."""

    step: int
    cell: Cell
    data: pd.DataFrame


class DumpTable:
    """Frame-by-frame access to a LAMMPS text dump (``dump local`` or ``dump custom``).

    The constructor reads the file once and keeps, per frame, the step, the row count and
    the byte offset of the first row: memory grows with the number of frames by three
    integers, never with the file size.  ``frame(i)`` / ``at_step(step)`` parse one frame.
    """

    def __init__(self, path):
        self.path = Path(path)
        steps, rows, offsets, cells = [], [], [], []
        self.columns: Optional[list[str]] = None
        with open(self.path, "rb") as f:
            while True:
                line = f.readline()
                if not line:
                    break
                if not line.startswith(b"ITEM: TIMESTEP"):
                    raise ValueError(f"{self.path}: expected 'ITEM: TIMESTEP' at byte {f.tell() - len(line)}")
                step = int(f.readline())
                f.readline()                     # ITEM: NUMBER OF ENTRIES / ATOMS
                n = int(f.readline())
                box = f.readline().decode()
                bounds = [f.readline().decode() for _ in range(3)]
                header = f.readline().decode().split()[2:]
                if self.columns is None:
                    self.columns = header
                elif header != self.columns:
                    raise ValueError(f"{self.path}: columns change at step {step}")
                steps.append(step)
                rows.append(n)
                offsets.append(f.tell())
                cells.append(Cell.from_dump_header(box, bounds))
                for _ in range(n):
                    f.readline()
        self.steps = np.asarray(steps, dtype=np.int64)
        self.rows = np.asarray(rows, dtype=np.int64)
        self._offsets = offsets
        self.cells = cells
        self._by_step = {int(s): i for i, s in enumerate(steps)}   # a repeated step keeps its last frame

    def __len__(self) -> int:
        return len(self._offsets)

    def frame(self, i: int) -> DumpFrame:
        n = int(self.rows[i])
        if n == 0:
            data = pd.DataFrame({c: pd.Series(dtype=float) for c in self.columns})
        else:
            with open(self.path, "rb") as f:
                f.seek(self._offsets[i])
                data = pd.read_csv(f, sep=r"\s+", header=None, names=self.columns, nrows=n, engine="c")
        return DumpFrame(int(self.steps[i]), self.cells[i], data)

    def at_step(self, step: int) -> DumpFrame:
        try:
            return self.frame(self._by_step[int(step)])
        except KeyError:
            raise KeyError(f"{self.path.name}: no frame at step {step}") from None

    def __iter__(self) -> Iterator[DumpFrame]:
        for i in range(len(self)):
            yield self.frame(i)


def open_contacts(path) -> DumpTable:
    """The per-contact dump of a stage (columns :data:`CONTACT_COLUMNS`)."""
    table = DumpTable(path)
    missing = [c for c in CONTACT_COLUMNS if table.columns and c not in table.columns]
    if missing:
        raise ValueError(f"{path}: contact dump lacks columns {missing}")
    return table
