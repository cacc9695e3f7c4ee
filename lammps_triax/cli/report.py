"""``lammps-triax report``: the study's figure set and claim table from run folders; the work is in
:mod:`lammps_triax.report`."""
from __future__ import annotations

import sys
from pathlib import Path

from lammps_triax.report import make_report


def _cli(args) -> int:
    res = make_report(args.run_folders, args.out, args.lab_dir,
                      say=lambda s: print(s, file=sys.stderr))
    for p in res["kind"]:
        print(p)
    for num, (p, missing) in res["study"].items():
        print(p if p else f"Figure {num}: not drawn (missing: {', '.join(missing)})")
    print(res["claims"])
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("report", help="the study's figures (4.1-4.13, and by kind) with lab curves, and "
                                             "claims.md, from finished run folders")
    p.add_argument("run_folders", type=Path, nargs="+",
                   help="run folders, or folders of them (a program's, a whole --out of lammps-triax run)")
    p.add_argument("--out", type=Path, required=True, help="folder for the PNGs and claims.md")
    p.add_argument("--lab-dir", type=Path, default=None, help="KFS lab data folder (default ../shared/kfsdb)")
    p.set_defaults(func=_cli)
