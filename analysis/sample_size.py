"""Sample-size study for the full KFS diagnosis: are the diagnosed features of a 500- or
1000-sphere periodic cell within their seed scatter of a 2000-sphere one?

The KFS issue asks for 1000 spheres, or the size that a committed sample-size study shows gives
the features within their seed scatter.  This runs the diagnosis's own simulation of three lab
tests at 200 kPa (TMD3 loose, TMD8 medium, TMD23 dense; drained to 25 % at the checked inertial
number I = 1e-3, the thesis contact law of ``programs/diagnose/kfs_thesis.toml``) at 500, 1000
and 2000 spheres with seeds as replicates, and computes every ranked feature
(``discrepancy.curves.curve_features``).  A size N passes a feature where

    |mean_N − mean_2000| ≤ sd_N,

the size's bias is smaller than one specimen's scatter (the noise unit of the diagnosis);
``z = (mean_N − mean_2000) / sqrt(sd_N²/n_N + sd_2000²/n_2000)`` says whether the bias is
resolved at all.  The preparation friction is fixed per test (the thesis programs' matching at
1000 spheres), so e0 may differ between sizes: it is reported, since the diagnosis matches each
size against its own limit void ratios.  Each run's wall time and steps give the cost per
particle-step that the study planner uses.

    python3 analysis/sample_size.py --jobs 2 --runs runs/sample_size --out analysis/results/sample_size

writes ``runs.csv`` (features, e0, steps and wall time per run), ``summary.csv`` (per size, test
and feature: mean, sd, bias against 2000, z, pass) and ``summary.md``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lammps_triax.discrepancy.curves import curve_features, rank_feature_names  # noqa: E402
from lammps_triax.discrepancy.design import PlannedTest, spec_for_test  # noqa: E402
from lammps_triax.discrepancy.features import curve_from_history  # noqa: E402
from lammps_triax.model.program import load_program  # noqa: E402
from lammps_triax.model.rates import VERIFIED_I  # noqa: E402
from lammps_triax.workflows.sweep import run_specs  # noqa: E402

#: test -> (p'0 kPa, preparation friction): the thesis programs' μ_prep at 1000 spheres
#: (programs/thesis/drained.toml: TMD8 0.15, TMD23 0.0) and a loose one for TMD3
TESTS = {"TMD3": (200.0, 0.30), "TMD8": (200.0, 0.15), "TMD23": (200.0, 0.0)}
REFERENCE = 2000


def spec(base, test: str, n: int, seed: int, eps_end: float, history_every: int):
    p0, mu = TESTS[test]
    b = dataclasses.replace(base, sample=dataclasses.replace(base.sample, n=n),
                            output=dataclasses.replace(base.output, history_every=history_every),
                            # dense samples sheared to 25 % reach p' near 1 MPa (the thesis programs' guard)
                            numerics=dataclasses.replace(base.numerics, max_overlap=0.3))
    t = PlannedTest(id=test, kind="drained", p0_kPa=p0, e0=float("nan"), rd=float("nan"), eps_end=eps_end, mu_prep=mu)
    return spec_for_test(b, t, seed, rate=0.08, tag=f"n{n}", inertial_number=VERIFIED_I)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "analysis" / "results" / "sample_size")
    ap.add_argument("--runs", type=Path, default=None, help="run folders (default OUT/runs, not committed)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 1000, REFERENCE])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--tests", nargs="+", default=list(TESTS))
    ap.add_argument("--eps-end", type=float, default=0.25)
    ap.add_argument("--history-every", type=int, default=100, help="steps per history row (0.1 %% strain is ~300 steps)")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    base = load_program(ROOT / "programs" / "diagnose" / "kfs_thesis.toml").runs[0]
    runs = args.runs or args.out / "runs"
    keys = [(t, n, s) for n in sorted(args.sizes) for t in args.tests for s in args.seeds]
    specs = [spec(base, t, n, s, args.eps_end, args.history_every) for t, n, s in keys]
    results = run_specs(specs, runs, jobs=args.jobs)
    rows = []
    for (test, n, seed), r in zip(keys, results):
        row = {"test": test, "n": n, "seed": seed, "status": r.status}
        rec = json.loads((Path(r.folder) / "run.json").read_text()) if (Path(r.folder) / "run.json").exists() else {}
        if rec.get("status") != "complete":       # recorded in the table, never dropped silently
            row["failed"] = (rec.get("reason") or r.error or r.status).splitlines()[0]
            rows.append(row)
            print(row, flush=True)
            continue
        h = pd.read_csv(Path(r.folder) / "history.csv", comment="#")
        f = curve_features(curve_from_history(h, "drained"), "drained", args.eps_end)
        st = {x["label"]: x for x in rec["stages"]}
        row.update({"e0": float(h[h.stage == "equilibrate"]["e"].iloc[-1]),
                    "steps": sum(x["steps"] for x in rec["stages"]),
                    "compress_steps": st["compress"]["steps"], "wall_s": rec["wall_s"],
                    "compress_wall_s": st["compress"]["wall_s"], "shear_wall_s": st["drained"]["wall_s"],
                    "shear_steps": st["drained"]["steps"], "rate": rec["spec"]["stages"][2]["rate"]})
        row.update({k: f.get(k, np.nan) for k in rank_feature_names("drained", args.eps_end)})
        rows.append(row)
        print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()
               if k in ("test", "n", "seed", "e0", "steps", "wall_s", "phi_peak_deg", "E01_MPa")}, flush=True)
    df = pd.DataFrame(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    df.to_csv(args.out / "runs.csv", index=False, float_format="%.6g")
    ok = df[df["failed"].isna()] if "failed" in df else df
    feats = ["e0", *rank_feature_names("drained", args.eps_end)]
    ref_n = max(args.sizes)
    summary = []
    for (test, n), g in ok.groupby(["test", "n"]):
        ref = ok[(ok.test == test) & (ok.n == ref_n)]
        if len(g) < 2 or len(ref) < 2:        # no scatter to compare with: said in the table, not dropped
            summary.append({"test": test, "n": n, "feature": "(all)", "seeds": len(g), "note":
                            f"{len(g)} runs at n = {n}, {len(ref)} at n = {ref_n}: fewer than two"})
            continue
        for k in feats:
            m, sd = float(g[k].mean()), float(g[k].std(ddof=1))
            mr, sdr = float(ref[k].mean()), float(ref[k].std(ddof=1))
            bias = m - mr
            se = np.sqrt(sd ** 2 / len(g) + sdr ** 2 / len(ref))
            summary.append({"test": test, "n": n, "feature": k, "seeds": len(g), "mean": m, "sd": sd,
                            f"mean_{ref_n}": mr, f"sd_{ref_n}": sdr, "bias": bias,
                            "bias_over_sd": abs(bias) / sd if sd > 0 else np.inf,
                            "z": bias / se if se > 0 else np.nan,
                            "within_seed_scatter": bool(abs(bias) <= sd) if n != ref_n else True})
    s = pd.DataFrame(summary)
    s.to_csv(args.out / "summary.csv", index=False, float_format="%.5g")
    _markdown(ok, s, ref_n, args, args.out / "summary.md")
    print((args.out / "summary.md").read_text())
    return 0


def _markdown(ok: pd.DataFrame, s: pd.DataFrame, ref_n: int, args, path: Path) -> None:
    lines = ["# Sample size: features against the largest cell", "",
             f"Command: `python3 analysis/sample_size.py --jobs {args.jobs} --sizes {' '.join(map(str, args.sizes))} "
             f"--seeds {' '.join(map(str, args.seeds))} --eps-end {args.eps_end:g}`", "",
             "A size passes a feature where |mean_N − mean_ref| ≤ sd_N (one specimen's scatter at that size).", "",
             "| n | test | features within seed scatter | largest bias/sd (feature) | e0 (mean ± sd) |", "|---|---|---|---|---|"]
    for (n, test), g in s[s.feature != "e0"].groupby(["n", "test"]):
        worst = g.loc[g["bias_over_sd"].idxmax()]
        e = s[(s.n == n) & (s.test == test) & (s.feature == "e0")].iloc[0]
        lines.append(f"| {n} | {test} | {int(g.within_seed_scatter.sum())} of {len(g)} | "
                     f"{worst.bias_over_sd:.2f} ({worst.feature}) | {e['mean']:.4f} ± {e['sd']:.4f} |")
    lines += ["", "Cost per run (wall time of the run, jobs in parallel on this machine):", "",
              "| n | runs | steps (mean) | wall s (mean) | µs per particle-step |", "|---|---|---|---|---|"]
    for n, g in ok.groupby("n"):
        lines.append(f"| {n} | {len(g)} | {g.steps.mean():.0f} | {g.wall_s.mean():.0f} | "
                     f"{1e6 * (g.wall_s / (g.steps * n)).mean():.3f} |")
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
