"""``lammps-triax show``: validate a program and list its runs."""
from __future__ import annotations

import json
from pathlib import Path
from lammps_triax.model.program import load_program
from lammps_triax.workflows.batch import check_specs


def _show(args) -> int:
    prog = load_program(args.program)
    check_specs(prog.runs)     # what run refuses, show refuses
    for spec in prog.runs:
        print(json.dumps(spec.to_dict(), indent=1) if args.full else
              f"{spec.name}: n={spec.sample.n} {spec.sample.boundary} seed={spec.sample.seed} stages="
              + ",".join(s.kind for s in spec.stages))
    return 0


def register(subparsers) -> None:
    s = subparsers.add_parser("show", help="validate a program and list its runs")
    s.add_argument("program", type=Path)
    s.add_argument("--full", action="store_true")
    s.set_defaults(func=_show)
