"""The overlap guard's default (numerics.max_overlap): how large do overlaps get in a dense undrained
test that dilates past p′ = 1 MPa, with a packing that is not blowing up?  (issue 21, item 5)

Dense periodic samples (μ_prep = 0, the suite's fast compression, then equilibrate) sheared
undrained at the checked I = 1e-3 to ``--eps`` with the guard wide open (0.9); after every chunk
the largest overlap over the smaller radius of its contact (the guard's measure), p′, q, the
unbalanced-force ratio and the kinetic energy are recorded.

    python3 analysis/overlap_guard.py --n 300 --seeds 1 2 --eps 0.12 --out analysis/results/overlap_guard
"""
from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lammps_triax.lammps.driver import LammpsSession  # noqa: E402
from lammps_triax.lammps.plan import build_plan  # noqa: E402
from lammps_triax.model.specs import Compress, Equilibrate, Numerics, Output, RunSpec, Sample, Undrained  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--eps", type=float, default=0.12)
    ap.add_argument("--out", type=Path, default=ROOT / "analysis/results/overlap_guard")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    rows = []
    for seed in a.seeds:
        spec = RunSpec(name=f"og_s{seed}", sample=Sample(n=a.n, mu_prep=0.0, seed=seed),
                       stages=(Compress(gain=8.0, max_rate=8.0), Equilibrate(),
                               Undrained(inertial_number=1e-3, eps_a_end=a.eps)),
                       numerics=Numerics(max_overlap=0.9), output=Output(history_every=1000))
        plan = build_plan(spec)
        folder = a.out / "work" / spec.name
        folder.mkdir(parents=True, exist_ok=True)
        s = LammpsSession(plan, folder)
        s.setup()

        def record(stage, steps, info, s=s, seed=seed):
            if stage.kind == "undrained":
                rows.append({"seed": seed, "step": s.step(), "eps_a": s.var("eps_a"), "p_kPa": s.var("p") / 1e3,
                             "q_kPa": s.var("q") / 1e3, "ub": s.var("ub"), "ke_J": s.var("ke"),
                             "max_overlap": s.max_overlap_ratio()})
        for st in plan.stages:
            s.run_stage(st, progress=record)
        s.close()
    by = {}
    for r in rows:
        by.setdefault(r["seed"], []).append(r)
    summary = {}
    for seed, rs in by.items():
        hi = [r for r in rs if r["p_kPa"] > 1000]
        summary[seed] = {"p_max_kPa": max(r["p_kPa"] for r in rs), "max_overlap": max(r["max_overlap"] for r in rs),
                         "max_overlap_above_1MPa": max((r["max_overlap"] for r in hi), default=None),
                         "eps_a_first_above_0.15": next((r["eps_a"] for r in rs if r["max_overlap"] > 0.15), None),
                         "p_kPa_first_above_0.15": next((r["p_kPa"] for r in rs if r["max_overlap"] > 0.15), None),
                         "ub_max": max(r["ub"] for r in rs)}
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "overlap_guard.json").write_text(json.dumps(
        {"command": "python3 analysis/overlap_guard.py " + " ".join(argv or sys.argv[1:]), "summary": summary,
         "rows": rows}, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
