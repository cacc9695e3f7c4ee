"""Command line: ``lammps-triax <command> ...`` (also ``python -m lammps_triax``)."""
from __future__ import annotations

import argparse
import signal
import sys
import warnings

from lammps_triax.cli import bench, diagnose, export, limits, plot, report, run, show, yade
from lammps_triax.lammps.driver import RunFailed
from lammps_triax.model.validation import SpecError
from lammps_triax.runs.lock import RunFolderError
from lammps_triax.workflows.executor import Interrupted, JobFailed

# every sub-command, in the order ``lammps-triax --help`` lists them; each module's register(subparsers)
# adds its sub-parser(s) (export: export and collect; diagnose: diagnose and mechanisms)
COMMANDS = (run, show, plot, export, limits, yade, bench, diagnose, report)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="lammps-triax", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    for module in COMMANDS:
        module.register(sub)
    return ap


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
        # (the other many-run commands reuse complete runs and continue the others by themselves)
        again = "resume with --resume" if args.command == "run" else "the same command continues its runs"
        print(f"lammps-triax: interrupted; {again}", file=sys.stderr)
        return 128 + (signal.SIGTERM if isinstance(exc, Interrupted) else signal.SIGINT)
    except Exception as exc:  # noqa: BLE001 - one clear line for run failures, traceback with -X dev
        if isinstance(exc, (RunFailed, RunFolderError, JobFailed, FileNotFoundError)):
            print(f"lammps-triax: error: {exc}", file=sys.stderr)
            return 1
        raise


if __name__ == "__main__":
    sys.exit(main())
