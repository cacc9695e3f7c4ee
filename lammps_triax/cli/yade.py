"""``lammps-triax yade-check``: a program run in LAMMPS and YADE from the same packing, compared; the work
is in :mod:`lammps_triax.yade.check`."""
from __future__ import annotations

from pathlib import Path

from lammps_triax.yade.check import yade_check


def _cli(args) -> int:
    csv_path, md_path, figs = yade_check(args.program, args.out, only=args.only, remaps=tuple(args.remap or ()),
                                         eps_end=args.eps_end, yade=not args.no_yade, progress=not args.quiet,
                                         from_yade_packing=args.from_yade_packing)
    print(md_path.read_text())
    for p in (csv_path, md_path, *figs):
        print(p)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("yade-check", help="run a program in LAMMPS and YADE from the same packing and compare")
    p.add_argument("program", type=Path)
    p.add_argument("--out", type=Path, default=Path("yade_check"), help="output folder (default: yade_check)")
    p.add_argument("--only", nargs="*", help="only these run names")
    p.add_argument("--remap", nargs="*", choices=("x", "v", "affine"),
                   help="also shear in LAMMPS with these kinematics (the evidence for numerics.remap)")
    p.add_argument("--eps-end", type=float, default=None, help="end every shear stage at this axial strain instead")
    p.add_argument("--no-yade", action="store_true", help="LAMMPS only (no YADE installed)")
    p.add_argument("--from-yade-packing", action="store_true",
                   help="start each run from its cloud compressed in YADE and exported as a packing file "
                        "(sample.packing), then prepare and shear it in both codes")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cli)
