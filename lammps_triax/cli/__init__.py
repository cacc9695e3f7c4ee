"""Command line: ``lammps-triax <command> ...`` (also ``python -m lammps_triax``)."""
from __future__ import annotations

import argparse
import json
import signal
import sys
import warnings
from pathlib import Path

from lammps_triax.workflows.executor import add_scheduler_option
from lammps_triax.model.validation import SpecError


def _run(args) -> int:
    from lammps_triax.workflows.batch import run_program
    return run_program(args.program, args.out, force=args.force, resume=args.resume, jobs=args.jobs,
                       only=args.only, progress=not args.quiet, inertial_number=args.inertial_number,
                       fast=args.fast, scheduler=args.scheduler)


def _show(args) -> int:
    from lammps_triax.workflows.batch import check_specs
    from lammps_triax.model.program import load_program
    prog = load_program(args.program)
    check_specs(prog.runs)     # what run refuses, show refuses
    for spec in prog.runs:
        print(json.dumps(spec.to_dict(), indent=1) if args.full else
              f"{spec.name}: n={spec.sample.n} {spec.sample.boundary} seed={spec.sample.seed} stages="
              + ",".join(s.kind for s in spec.stages))
    return 0


def _plot(args) -> int:
    from lammps_triax.report.plots import plot_run, run_state_note
    paths = plot_run(args.run_dir, lab=args.lab, lab_dir=args.lab_dir, out=args.out, dumps=args.dumps)
    for p in paths:
        print(p)
    note = run_state_note(args.run_dir)
    if note:
        print(f"lammps-triax: warning: {args.run_dir}: {note}", file=sys.stderr)
    if not paths:
        raise SpecError(f"{args.run_dir}: no figure: history.csv has no rows of a stage the figures show")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="lammps-triax", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run every run of one or several programs (TOML files or folders of them)")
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

    s = sub.add_parser("show", help="validate a program and list its runs")
    s.add_argument("program", type=Path)
    s.add_argument("--full", action="store_true")
    s.set_defaults(func=_show)

    p = sub.add_parser("plot", help="figures (PNG) of a finished run")
    p.add_argument("run_dir", type=Path)
    p.add_argument("--lab", help="lab test id to overlay (e.g. TMD8)")
    p.add_argument("--lab-dir", type=Path, default=None, help="lab data folder (default ../shared/kfsdb)")
    p.add_argument("--out", type=Path, default=None, help="folder for the PNGs (default RUN_DIR/figures)")
    p.add_argument("--dumps", action="store_true", help="also the fabric figure from the run's dumps (lammps_triax.postprocess)")
    p.set_defaults(func=_plot)

    for extra in _extensions():
        extra(sub)
    return ap


def _extensions():
    """Sub-commands contributed by other modules (each a function adding its sub-parser)."""
    import importlib
    out = []
    for mod, fn in (("lammps_triax.runs.export", "add_cli"), ("lammps_triax.workflows.preparation", "add_cli"),
                    ("lammps_triax.yade.harness", "add_cli"), ("lammps_triax.workflows.bench", "add_cli"),
                    ("lammps_triax.cli.diagnose", "register"), ("lammps_triax.report", "add_cli")):
        try:
            out.append(getattr(importlib.import_module(mod), fn))
        except (ImportError, AttributeError):
            continue
    return out


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    warnings.simplefilter("default")
    try:
        return int(args.func(args) or 0)
    except SpecError as exc:
        print(f"lammps-triax: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:   # Ctrl-C, or SIGTERM while a cluster runs (executor.Interrupted)
        from lammps_triax.workflows.executor import Interrupted
        # (the other many-run commands reuse complete runs and continue the others by themselves)
        again = "resume with --resume" if args.command == "run" else "the same command continues its runs"
        print(f"lammps-triax: interrupted; {again}", file=sys.stderr)
        return 128 + (signal.SIGTERM if isinstance(exc, Interrupted) else signal.SIGINT)
    except Exception as exc:  # noqa: BLE001 - one clear line for run failures, traceback with -X dev
        from lammps_triax.lammps.driver import RunFailed
        from lammps_triax.workflows.executor import JobFailed
        from lammps_triax.runs.lock import RunFolderError
        if isinstance(exc, (RunFailed, RunFolderError, JobFailed, FileNotFoundError)):
            print(f"lammps-triax: error: {exc}", file=sys.stderr)
            return 1
        raise


if __name__ == "__main__":
    sys.exit(main())
