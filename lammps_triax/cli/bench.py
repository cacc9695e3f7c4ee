"""``lammps-triax bench``: benchmarks (per-step cost vs YADE, scaling, time to solution); the work is in
:mod:`lammps_triax.workflows.bench`."""
from __future__ import annotations

from pathlib import Path

from lammps_triax.model.validation import SpecError
from lammps_triax.workflows.bench import run_bench
from lammps_triax.workflows.executor import add_scheduler_option


def check_bench_args(a) -> None:
    """``bench`` counts: positive, before anything runs."""
    for key, v in (("--steps", a.steps), ("--repeats", a.repeats), ("--jobs", a.jobs)):
        if v < 1:
            raise SpecError(f"{key} {v}: give at least 1")
    if a.inertial_number is not None and not a.inertial_number > 0:
        raise SpecError(f"--inertial-number {a.inertial_number:g}: give a positive number")


def _bench(a) -> int:
    check_bench_args(a)
    return run_bench(a.out, a.sections, a.steps, a.repeats, a.programs, a.jobs, a.neigh, a.inertial_number, a.fast,
                     a.scheduler) and 0


def register(subparsers) -> None:
    b = subparsers.add_parser("bench", help="benchmarks (per-step cost vs YADE, scaling, time to solution); writes bench.json")
    b.add_argument("--out", type=Path, default=Path("analysis/bench"))
    b.add_argument("--sections", nargs="*", default=["per_step", "scaling"], choices=["per_step", "profile", "scaling", "tts", "sweep_scaling"])
    b.add_argument("--steps", type=int, default=20000)
    b.add_argument("--repeats", type=int, default=3)
    b.add_argument("--programs", nargs="*", type=Path, default=None,
                   help="programs (files or folders) for the time-to-solution section, run as one command")
    b.add_argument("--jobs", type=int, default=2,
                   help="workers of the time-to-solution run; the sweep scaling runs on 1 .. JOBS local workers")
    add_scheduler_option(b)
    b.add_argument("--neigh", nargs="+", default=["nsq", "bin"], choices=["nsq", "bin"],
                   help="neighbour-list styles of the scaling section")
    b.add_argument("--inertial-number", type=float, default=None, help="time-to-solution runs at this target I")
    b.add_argument("--fast", action="store_true", help="time-to-solution runs with 'run --fast' (the checked I)")
    b.set_defaults(func=_bench)
