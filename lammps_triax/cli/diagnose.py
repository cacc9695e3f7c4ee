"""``lammps-triax diagnose`` and ``lammps-triax mechanisms``: the sub-commands of the discrepancy
study (:mod:`lammps_triax.discrepancy.study`).  Defaults come from
:class:`~lammps_triax.discrepancy.options.Options`, never typed here again."""
from __future__ import annotations

import json
from pathlib import Path

from lammps_triax.discrepancy.mechanisms import MECHANISMS, library_table, runnable
from lammps_triax.discrepancy.options import Options, default
from lammps_triax.discrepancy.study import diagnose, plan_study
from lammps_triax.workflows.executor import add_scheduler_option


def _diagnose(args) -> int:
    opts = Options(tests=args.tests, calibrate=args.calibrate, target_tests=args.target_tests, seeds=tuple(args.seeds),
                   signature_seeds=tuple(args.signature_seeds) if args.signature_seeds else None,
                   calibration_seeds=tuple(args.calibration_seeds) if args.calibration_seeds else None,
                   max_strain=args.max_strain, rate=args.rate, inertial_number=args.inertial_number, matching=args.matching, density=args.density,
                   mu_grid=tuple(args.mu_grid), mu_resolution=args.mu_resolution, limit_p_kPa=args.limit_p,
                   matching_seeds=tuple(args.matching_seeds) if args.matching_seeds else None,
                   mechanisms=args.mechanisms, maxiter=args.maxiter, jobs=args.jobs, scheduler=args.scheduler,
                   p_ref=args.p_ref * 1e3 if args.p_ref else None, measured_scatter=args.measured_scatter,
                   lab_noise_kPa=args.lab_noise_kPa, liquefied_fraction=args.liquefied_fraction,
                   calibration=args.calibration, calibration_budget=args.calibration_budget,
                   max_mechanisms=args.max_mechanisms, rematch=args.rematch, stop_after=args.stop_after,
                   runs_dir=str(args.runs_dir) if args.runs_dir else None, figures=not args.no_figures)
    if args.plan:
        b = plan_study(args.measured_dir, args.baseline, args.out, opts)
        print(b.table())
        return 0
    res = diagnose(args.measured_dir, args.baseline, args.out, opts)
    g = res["gain"]
    gain = (f"{100 * g['mean']:.0f} % (95 % {100 * g['lower95']:.0f} … {100 * g['upper95']:.0f} %)"
            if g is not None else "–")
    part = f"partial (stopped after the {res['stopped_after']}); " if res.get("stopped_after") else ""
    print(f"{part}cause: {res['cause']}; held-out gain: {gain}; see {args.out / 'report.md'}")
    return 0


def _mechanisms(args) -> int:
    if args.json:
        print(json.dumps([m.describe() for m in MECHANISMS.values()], indent=1))
    else:
        print(library_table())
    return 0


def register(sub) -> None:
    """Add the ``diagnose`` and ``mechanisms`` sub-commands to ``sub`` (argparse sub-parsers)."""
    d = sub.add_parser("diagnose", help="compare with measured tests, name the cause, extend, calibrate, measure the gain")
    d.add_argument("measured_dir", type=Path, help="tidy KFS-layout folder (tests.csv) or folder of .dat files")
    d.add_argument("--baseline", type=Path, required=True, help="program (TOML) of the baseline model")
    d.add_argument("--out", type=Path, required=True, help="output folder (diagnosis.json, report.md, runs/)")
    d.add_argument("--tests", nargs="*", help="test ids (default: every triaxial compression test)")
    d.add_argument("--calibrate", nargs="*", help="calibration test ids (default: drained tests nearest 200 kPa)")
    d.add_argument("--target-tests", nargs="*", help="drained test ids of the friction-angle targets "
                                                     "(default: the calibration tests)")
    d.add_argument("--seeds", nargs="*", type=int, default=list(default("seeds")))
    d.add_argument("--max-strain", type=float, default=default("max_strain"), help="shear no further than this (fraction)")
    d.add_argument("--rate", type=float, default=default("rate"), help="shearing strain rate (1/s; default: the program's)")
    d.add_argument("--inertial-number", type=float, default=default("inertial_number"),
                   help="shear every test at this inertial number at its p'0 instead of one rate "
                        "(1e-3 is the checked one: lammps_triax/model/rates.py)")
    d.add_argument("--matching", choices=["relative_density", "void_ratio"], default=default("matching"))
    d.add_argument("--mechanisms", nargs="*", help=f"candidates (default: {' '.join(runnable())})")
    d.add_argument("--maxiter", type=int, default=default("maxiter"), help="optimiser evaluations (per fitted parameter for several)")
    d.add_argument("--p-ref", type=float, default=None, help="kPa, Hertz switch-on pressure (default: geometric mean p′0)")
    d.add_argument("--jobs", type=int, default=default("jobs"), help="simulations in parallel (local Dask worker processes)")
    add_scheduler_option(d)
    d.add_argument("--signature-seeds", nargs="*", type=int, help="seeds of the signature sweeps (default: first two)")
    d.add_argument("--calibration-seeds", nargs="*", type=int, help="seeds of the calibration (default: first two)")
    d.add_argument("--density", choices=["lookup", "per_specimen"], default=default("density"),
                   help="lookup: e0(mu_prep) per p'0, seed mean; per_specimen: lammps_triax.workflows.preparation per seed")
    d.add_argument("--mu-grid", nargs="*", type=float, default=list(default("mu_grid")),
                   help="preparation frictions of the density lookup (first and last: the limit void ratios)")
    d.add_argument("--mu-resolution", type=float, default=default("mu_resolution"))
    d.add_argument("--matching-seeds", nargs="*", type=int, help="seeds of the density lookup (default: all seeds)")
    d.add_argument("--limit-p", type=float, default=default("limit_p_kPa"), help="kPa, pressure of the DEM limit void ratios")
    d.add_argument("--measured-scatter", type=float, default=default("measured_scatter"),
                   help="specimen scatter of the measured data relative to one DEM seed's (default 1)")
    d.add_argument("--calibration", choices=("bounded", "gp"), default=default("calibration"),
                   help="bounded: scipy's bounded search (--maxiter evaluations); gp: the Gaussian-process surrogate "
                        "(lammps_triax/discrepancy/gp_calibration.py), --calibration-budget evaluations")
    d.add_argument("--calibration-budget", type=int, default=default("calibration_budget"),
                   help="evaluations of --calibration gp (default 10 per fitted parameter)")
    d.add_argument("--max-mechanisms", type=int, default=default("max_mechanisms"),
                   help="the most mechanisms the re-ranked residuals may add up to (default 3; 1: the named cause alone)")
    d.add_argument("--lab-noise-kPa", type=float, default=default("lab_noise_kPa"),
                   help="absolute resolution of the measured stresses, kPa (noise floor; default 1)")
    d.add_argument("--liquefied-fraction", type=float, default=default("liquefied_fraction"),
                   help="p′ below this fraction of p′0 counts as liquefied, p′ ≈ 0 (noise floor; default 0.05)")
    d.add_argument("--runs-dir", type=Path, default=None, help="folder of the run folders (default OUT/runs)")
    d.add_argument("--no-figures", action="store_true")
    d.add_argument("--rematch", action="store_true",
                   help="re-match the densities under an extended model whose probe shifts the prepared relative "
                        "density by more than 0.02 (its own limit void ratios and lookup: cohesion packs looser)")
    d.add_argument("--stop-after", choices=("baseline", "ranking"), default=default("stop_after"),
                   help="a partial diagnosis: stop after the baseline runs (the comparison with the lab and the "
                        "targets' 'before') or after the ranking (the named cause); diagnosis.json says "
                        "complete: false, and the same command without it continues from the same runs")
    d.add_argument("--plan", action="store_true",
                   help="print the simulations the diagnosis will ask for, by purpose, and the estimated "
                        "time (lammps_triax/discrepancy/budget.py); run nothing")
    d.set_defaults(func=_diagnose)
    m = sub.add_parser("mechanisms", help="list the candidate mechanisms of the diagnosis")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=_mechanisms)
