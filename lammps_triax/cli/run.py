"""``lammps-triax run``: run every run of one or several programs."""
from __future__ import annotations

from pathlib import Path

from lammps_triax.workflows.executor import add_scheduler_option
from lammps_triax.workflows.batch import run_program


def _run(args) -> int:
    return run_program(args.program, args.out, force=args.force, resume=args.resume, jobs=args.jobs,
                       only=args.only, progress=not args.quiet, inertial_number=args.inertial_number,
                       fast=args.fast, scheduler=args.scheduler)


def register(subparsers) -> None:
    r = subparsers.add_parser("run", help="run every run of one or several programs (TOML files or folders of them)")
    r.add_argument("program", type=Path, nargs="+",
                   help="program files or folders (all their *.toml); with --jobs all runs share one pool")
    r.add_argument("--out", type=Path, default=Path("runs"), help="folder for the run folders (default: runs)")
    r.add_argument("--force", action="store_true", help="overwrite complete runs")
    r.add_argument("--resume", action="store_true", help="continue interrupted runs from their last completed stage")
    r.add_argument("--jobs", type=int, default=1,
                   help="runs (and density calibrations) in parallel: a local Dask cluster of JOBS worker processes, "
                        "one LAMMPS process per run")
    add_scheduler_option(r)
    r.add_argument("--only", nargs="*", help="run only these run names")
    r.add_argument("--quiet", action="store_true", help="no progress bars")
    r.add_argument("--inertial-number", type=float, default=None, metavar="I",
                   help="run every shear stage at target inertial number I instead of the program's rates "
                        "(rate = I / (d50 sqrt(rho/p'0)); lammps_triax/model/rates.py says which I was checked)")
    r.add_argument("--fast", action="store_true",
                   help="run the shear stages of the kinds checked for it at the checked inertial number "
                        "(lammps_triax/model/rates.py: VERIFIED_I, VERIFIED_KINDS) where that is faster than the "
                        "program's rate; run.json records it")
    r.set_defaults(func=_run)
