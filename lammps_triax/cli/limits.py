"""``lammps-triax limits``: limit void ratios and compression curves (table and figure); the work is in
:mod:`lammps_triax.workflows.preparation`."""
from __future__ import annotations

from pathlib import Path

from lammps_triax.io import atomic_write_text
from lammps_triax.model.program import load_program
from lammps_triax.model.specs import RunSpec, Sample
from lammps_triax.workflows.executor import Executor, Job, add_scheduler_option
from lammps_triax.workflows.preparation import (LimitSettings, Store, check_limit_settings, compress_cached, limits,
                                                limits_table, plot_limits)


def _limits_cli(args) -> int:
    settings = LimitSettings(p=args.p, curve=tuple(args.curve))
    check_limit_settings(settings)
    if args.program is not None:
        specs = load_program(args.program).runs
    else:
        specs = [RunSpec(name=f"limits_{b}", sample=Sample(n=args.n, boundary=b, seed=args.seed))
                 for b in args.boundary]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # default: beside the output folder, where 'lammps-triax run ... --out' keeps it (runs/_preparation)
    cache = Path(args.cache) if args.cache else out.parent / "_preparation"
    # every compression first, in parallel where --jobs or --scheduler give workers; then the table from the cache
    with Executor(args.jobs, args.scheduler) as ex:
        here = {"say": lambda s: print(s, flush=True)} if ex.inline else {}
        jobs = [Job(compress_cached, (spec, mu, list(settings.curve), cache), here, label=f"{spec.name}_mu{mu:g}")
                for spec in specs for mu in (settings.mu_dense, settings.mu_loose)
                if Store(spec, cache).find(mu, settings.curve) is None]
        ex.run_all(jobs, "a compression", desc="compressions")
    results = []
    for spec in specs:
        print(f"{spec.name}: {spec.sample.n} spheres, {spec.sample.boundary}, seed {spec.sample.seed}", flush=True)
        lim = limits(spec, settings, cache, curves=True, say=lambda s: print(s, flush=True))
        print(f"  e_min = {lim.e_min:.4f} (mu_prep {lim.mu_dense:g}), e_max = {lim.e_max:.4f} (mu_prep "
              f"{lim.mu_loose:g}) at {lim.p / 1e3:g} kPa", flush=True)
        results.append((spec, lim))
    table = limits_table(results)
    atomic_write_text(out / "limits.csv", table.to_csv(index=False))
    png = plot_limits(table, out / "compression_curves.png")
    print(out / "limits.csv")
    print(png)
    return 0


def register(subparsers) -> None:
    """``lammps-triax limits``: limit void ratios and compression curves (table and figure)."""
    p = subparsers.add_parser("limits", help="DEM limit void ratios (e_min, e_max) and compression curves e-p'")
    p.add_argument("program", type=Path, nargs="?", default=None,
                   help="program (TOML) whose runs give material, grading and sample (default: the thesis set)")
    p.add_argument("--boundary", nargs="+", choices=("walls", "periodic"), default=["walls", "periodic"],
                   help="without a program: boundary types (default both)")
    p.add_argument("--n", type=int, default=1000, help="without a program: particles (default 1000)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--p", type=float, default=LimitSettings.p, help="pressure of e_min/e_max, Pa (default 100e3)")
    p.add_argument("--curve", type=float, nargs="+", default=list(LimitSettings.curve),
                   help="compression curve pressures, Pa, starting at --p (default 100e3 ... 400e3)")
    p.add_argument("--out", type=Path, default=Path("runs/limits"), help="folder for limits.csv and the figure")
    p.add_argument("--jobs", type=int, default=1, help="compressions in parallel (local Dask worker processes)")
    add_scheduler_option(p)
    p.add_argument("--cache", type=Path, default=None,
                   help="preparation cache (default OUT/../_preparation, the one 'lammps-triax run --out' uses)")
    p.set_defaults(func=_limits_cli)
