"""``lammps-triax export`` (self-contained LAMMPS decks) and ``lammps-triax collect`` (their results
turned into run folders); the work is in :mod:`lammps_triax.runs.export`."""
from __future__ import annotations

from pathlib import Path

from lammps_triax.io import read_json
from lammps_triax.runs.export import collect, export_program


def _export(a) -> int:
    print("\n".join(str(p) for p in export_program(a.program, a.out, a.prepare_serial, a.force)))
    return 0


def _collect(a) -> int:
    bad = 0
    for p in collect(a.deck_dir):
        rec = read_json(p)
        print(f"{p.parent}: {rec['status']}" + (f" — {rec['reason']}" if rec["reason"] else ""))
        bad += rec["status"] != "complete"
    return 1 if bad else 0


def register(subparsers) -> None:
    e = subparsers.add_parser("export", help="write self-contained LAMMPS decks (one folder per run)")
    e.add_argument("program", type=Path)
    e.add_argument("--out", type=Path, required=True, help="deck folder")
    e.add_argument("--prepare-serial", action="store_true",
                   help="also write prep.lmp (preparation, serial) and shear.lmp (the rest, for mpirun) per run")
    e.add_argument("--force", action="store_true", help="export over deck folders that hold results (removes them)")
    e.set_defaults(func=_export)
    c = subparsers.add_parser("collect", help="turn a finished deck folder into run folders")
    c.add_argument("deck_dir", type=Path)
    c.set_defaults(func=_collect)
