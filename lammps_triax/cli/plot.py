"""``lammps-triax plot``: figures (PNG) of a finished run."""
from __future__ import annotations

import sys
from pathlib import Path

from lammps_triax.model.validation import SpecError
from lammps_triax.report.plots import plot_run, run_state_note


def _plot(args) -> int:
    paths = plot_run(args.run_dir, lab=args.lab, lab_dir=args.lab_dir, out=args.out, dumps=args.dumps)
    for p in paths:
        print(p)
    note = run_state_note(args.run_dir)
    if note:
        print(f"lammps-triax: warning: {args.run_dir}: {note}", file=sys.stderr)
    if not paths:
        raise SpecError(f"{args.run_dir}: no figure: history.csv has no rows of a stage the figures show")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("plot", help="figures (PNG) of a finished run")
    p.add_argument("run_dir", type=Path)
    p.add_argument("--lab", help="lab test id to overlay (e.g. TMD8)")
    p.add_argument("--lab-dir", type=Path, default=None, help="lab data folder (default ../shared/kfsdb)")
    p.add_argument("--out", type=Path, default=None, help="folder for the PNGs (default RUN_DIR/figures)")
    p.add_argument("--dumps", action="store_true", help="also the fabric figure from the run's dumps (lammps_triax.postprocess)")
    p.set_defaults(func=_plot)
