"""Rigid walls and sample preparation: the numbers of issue 4, as one script.

    python3 analysis/walls_study.py limits  --out runs/walls_study     # 1000 spheres, both boundaries
    python3 analysis/walls_study.py servo   --out runs/walls_study     # wall servo accuracy, drained
    python3 analysis/walls_study.py target  --out runs/walls_study --n 200 --rd 0.5

``limits``: e_min (μ_prep 0) and e_max (μ_prep 0.51) at 100 kPa and the compression curves to
400 kPa for rigid walls and the periodic cell (programs/thesis/limits.toml), next to the study's
rigid-wall values (e_min 0.65, e_max 0.88).  ``servo``: compression to 200 kPa, then drained
shear between walls; the largest deviation of each wall stress from its target at the end of
compression and on every quasi-static row of the shear.  ``target``: a target RD at 200 kPa on a
walls sample, calibrated, then run; the achieved RD.  Each part writes <part>.json in --out.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDY_WALLS = {"e_min": 0.65, "e_max": 0.88}


def part_limits(args) -> dict:
    from lammps_triax.workflows import preparation as prep
    from lammps_triax.model.program import load_program
    out = {}
    results = []
    for spec in load_program(ROOT / "programs/thesis/limits.toml").runs:
        spec = spec.replace(sample=dataclasses.replace(spec.sample, n=args.n))
        lim = prep.limits(spec, cache_dir=args.out / "_preparation", curves=True, say=print)
        out[spec.sample.boundary] = {"n": args.n, "e_min": lim.e_min, "e_max": lim.e_max,
                                     "curves": {str(mu): [(r["p"] / 1e3, r["e"], r["e_inner"]) for r in rows]
                                                for mu, rows in lim.curves.items()}}
        results.append((spec, lim))
    table = prep.limits_table(results)
    table.to_csv(args.out / "limits.csv", index=False)
    prep.plot_limits(table, args.out / "compression_curves.png")
    out["study_rigid_walls"] = STUDY_WALLS
    return out


def part_servo(args) -> dict:
    from lammps_triax.runs.runner import run_spec
    from lammps_triax.postprocess.history import read_history
    from lammps_triax.model.specs import Compress, Drained, Equilibrate, Output, RunSpec, Sample
    p0 = 200e3
    spec = RunSpec(name="servo", sample=Sample(n=args.n, boundary="walls", mu_prep=args.mu, p0=p0),
                   stages=(Compress(), Equilibrate(), Drained(rate=args.rate, eps_a_end=args.eps)),
                   output=Output(history_every=1000))
    t0 = time.time()
    rec = run_spec(spec, args.out / f"servo_n{args.n}", force=True, progress=False)
    h = read_history(args.out / f"servo_n{args.n}")
    d = h[h.stage == "drained"]
    static = d[d.ub < 0.01]
    ends = {s["label"]: max(abs(s[k] / p0 - 1) for k in ("sxx", "syy", "szz")) for s in rec["stages"][:2]}
    return {"n": args.n, "mu_prep": args.mu, "rate": args.rate, "eps_a_end": args.eps,
            "end_of_compression_max_dev": ends,
            "drained_max_dev": float(max((static[k] / (p0 / 1e3) - 1).abs().max() for k in ("sxx_kPa", "syy_kPa"))),
            "drained_rows": len(d), "collapse_rows": int(len(d) - len(static)),
            "gain": rec["plan"]["stages"][2]["gain"], "servo_every": rec["plan"]["walls"]["servo_every"],
            "wall_s": time.time() - t0}


def part_target(args) -> dict:
    from lammps_triax.workflows import preparation as prep
    from lammps_triax.runs.runner import run_spec
    from lammps_triax.model.specs import Compress, Equilibrate, Output, RunSpec, Sample
    spec = RunSpec(name=f"target_rd{args.rd:g}", sample=Sample(n=args.n, boundary="walls", target_rd=args.rd),
                   stages=(Compress(), Equilibrate()), output=Output(history_every=1000))
    resolved = prep.resolve_targets(spec, cache_dir=args.out / "_preparation", say=print)
    rec = run_spec(resolved, args.out / spec.name, force=True, progress=False)
    cal = prep.calibrate(spec, target_rd=args.rd, cache_dir=args.out / "_preparation")   # cached
    e0 = rec["stages"][0]["e"]
    return {"n": args.n, "target_rd": args.rd, "mu_prep": resolved.sample.mu_prep, "e0": e0,
            "rd": cal.limits.rd(e0), "e_min": cal.limits.e_min, "e_max": cal.limits.e_max,
            "points": cal.points}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("part", choices=("limits", "servo", "target"))
    ap.add_argument("--out", type=Path, default=Path("runs/walls_study"))
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--mu", type=float, default=0.1, help="servo: mu_prep")
    ap.add_argument("--rate", type=float, default=0.08, help="servo: axial strain rate (1/s)")
    ap.add_argument("--eps", type=float, default=0.02, help="servo: axial strain at the end")
    ap.add_argument("--rd", type=float, default=0.5, help="target: relative density")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    res = {"limits": part_limits, "servo": part_servo, "target": part_target}[args.part](args)
    path = args.out / f"{args.part}.json"
    path.write_text(json.dumps(res, indent=1, default=float) + "\n")
    print(json.dumps(res, indent=1, default=float)[:3000])
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
