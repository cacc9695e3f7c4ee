"""Rate convergence: is a target inertial number quasi-static enough?  (issue 9)

For each seed the same packing (serial runs with the same seed and history interval prepare
identically) is sheared at the target inertial number I and at I/4 (a 4× slower rate); the
differences at 1, 2, 5 and 10 % axial strain are compared with the seed-to-seed scatter (the
standard deviation over seeds at the slower rate).  The target passes where every
|mean paired difference| is below the scatter.

    python3 analysis/rate_convergence.py --out runs/rate_convergence                 # 1000 spheres, 3 seeds
    python3 analysis/rate_convergence.py --n 300 --seeds 1 2 --eps 0.05 --out runs/rc_quick

Drained: q, p′, eps_v; undrained (constant volume): q, p′; cyclic (constant volume, reversal at
|q| = --q-amp): N_liq (cycle of initial liquefaction, p′ ≤ 0.05 p′0; --max-cycles + 1 if not
reached) and p′ after 5 cycles (p′ at the 10th reversal).  Writes OUT/rate_convergence.csv (per
run), OUT/rate_convergence.md (the table) and OUT/rate_convergence.json (pass/fail per figure,
the rates, I and the wall times).
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import pandas as pd

from lammps_triax.postprocess.history import SHEAR_FIGURES, shear_figures
from lammps_triax.model.rates import rate_for_inertial_number
from lammps_triax.model.specs import (Compress, Cyclic, Drained, Equilibrate, Grading, Material, Numerics, Output, RunSpec,
                                Sample, Undrained)
from lammps_triax.workflows.sweep import run_specs

STRAINS = (0.01, 0.02, 0.05, 0.10)
COLUMNS = {"drained": SHEAR_FIGURES, "undrained": SHEAR_FIGURES[:2]}   # constant volume: no eps_v


def spec_for(kind: str, n: int, seed: int, I: float, eps: float, mu_prep: float, q_amp: float = 40e3,
             max_cycles: int = 15, max_overlap: float = 0.15) -> RunSpec:
    if kind == "cyclic":
        shear = Cyclic(inertial_number=I, q_amp=q_amp, max_cycles=max_cycles)
    else:
        shear = (Drained if kind == "drained" else Undrained)(inertial_number=I, eps_a_end=eps)
    return RunSpec(name=f"rc_{kind}_I{I:.3g}_s{seed}", sample=Sample(n=n, seed=seed, mu_prep=mu_prep),
                   stages=(Compress(), Equilibrate(), shear), output=Output(history_every=500),
                   numerics=Numerics(max_overlap=max_overlap))


def cyclic_figures(folder: Path, max_cycles: int) -> dict:
    rec = json.loads((folder / "run.json").read_text())
    c = rec["summary"]["cyclic"]
    c = c[0] if isinstance(c, list) else c        # one summary per cyclic stage
    hit = c["N_liq"].get("p_drop")
    p_rev = c.get("p_at_reversals_kPa", [])
    return {"N_liq@p_drop": float(hit["cycle"]) if isinstance(hit, dict) else float(max_cycles + 1),
            "p@5cycles": float(p_rev[9]) if len(p_rev) >= 10 else 0.0}


def table(rows: pd.DataFrame, kind: str, fast: float, slow: float) -> tuple[list[dict], str]:
    """Per figure: means at both rates, paired difference ± se, seed scatter, pass/fail."""
    d = rows[rows.kind == kind]
    a = d[d.I == fast].set_index("seed").sort_index()
    b = d[d.I == slow].set_index("seed").sort_index()
    out, lines = [], [f"### {kind}: I = {fast:.3g} against I = {slow:.3g} ({len(a)} seeds)", "",
                      "| figure | at I | at I/4 | paired difference | seed scatter (sd at I/4) | difference < scatter |",
                      "|---|---|---|---|---|---|"]
    for f in [c for c in a.columns if "@" in c and a[c].notna().any()]:
        diff = a[f] - b[f]
        sd = float(b[f].std(ddof=1))
        se = float(diff.std(ddof=1) / math.sqrt(len(diff))) if len(diff) > 1 else float("nan")
        ok = bool(abs(diff.mean()) <= sd)   # equal values (e.g. all liquefied before the 5th cycle) agree
        unit = " %" if f.startswith("eps_v") else ("" if f.startswith("N_liq") else " kPa")
        out.append({"kind": kind, "figure": f, "fast": float(a[f].mean()), "slow": float(b[f].mean()),
                    "diff": float(diff.mean()), "diff_se": se, "scatter": sd, "ok": ok})
        lines.append(f"| {f} | {a[f].mean():.4g}{unit} | {b[f].mean():.4g}{unit} | {diff.mean():+.3g} ± {se:.2g} | "
                     f"{sd:.3g} | {'yes' if ok else '**no**'} |")
    return out, "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--I", type=float, default=5e-4, help="target inertial number")
    ap.add_argument("--factor", type=float, default=4.0, help="how much slower the reference rate is")
    ap.add_argument("--eps", type=float, default=0.10, help="axial strain of the shear stages")
    ap.add_argument("--mu-prep", type=float, default=0.105, help="preparation friction (0.105: the study's TMD13/TMU2)")
    ap.add_argument("--kinds", nargs="+", default=["drained", "undrained"], choices=("drained", "undrained", "cyclic"))
    ap.add_argument("--q-amp", type=float, default=40e3, help="cyclic amplitude (Pa)")
    ap.add_argument("--max-cycles", type=int, default=15)
    ap.add_argument("--cyclic-mu-prep", type=float, default=0.51, help="preparation friction of the cyclic samples")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--undrained-max-overlap", type=float, default=0.15,
                    help="overlap guard of the undrained runs (a guard only: it changes no trajectory; dense "
                         "samples pass 1 MPa by 10 %% and exceed 0.15)")
    a = ap.parse_args(argv)
    slow = a.I / a.factor
    strains = tuple(e for e in STRAINS if e <= a.eps + 1e-12)
    specs = [spec_for(k, a.n, s, I, a.eps, a.cyclic_mu_prep if k == "cyclic" else a.mu_prep, a.q_amp, a.max_cycles,
                      a.undrained_max_overlap if k == "undrained" else 0.15)
             for k in a.kinds for s in a.seeds for I in (a.I, slow)]
    res = run_specs(specs, a.out, jobs=a.jobs)
    bad = [r.folder.name for r in res if not r.ok]
    if bad:
        raise SystemExit(f"failed runs: {bad}")
    recs = []
    for r in res:
        st = r.spec.stages[2]
        recs.append({"kind": st.kind, "seed": r.spec.sample.seed, "I": st.inertial_number, "rate": st.rate,
                     "wall_s": json.loads((r.folder / "run.json").read_text()).get("wall_s"),
                     **(cyclic_figures(r.folder, a.max_cycles) if st.kind == "cyclic"
                        else shear_figures(r.history, st.kind, strains, COLUMNS[st.kind]))})
    rows = pd.DataFrame(recs)
    name = "rate_convergence" + ("_cyclic" if a.kinds == ["cyclic"] else "")
    rows.to_csv(a.out / f"{name}.csv", index=False)
    p0 = Sample().p0
    d50, rho = Grading().d50_dem, Material().density
    head = [f"# Rate convergence: I = {a.I:.3g} against I/{a.factor:g}", "",
            f"{a.n} spheres, periodic, μ_prep {a.mu_prep} (cyclic: {a.cyclic_mu_prep}, q_amp {a.q_amp / 1e3:g} kPa), p′0 {p0 / 1e3:g} kPa, seeds {a.seeds}; rates "
            f"{rate_for_inertial_number(a.I, d50, rho, p0):.4g} and {rate_for_inertial_number(slow, d50, rho, p0):.4g} "
            f"1/s at p′0 (I = ε̇ d50 √(ρ/p′), lammps_triax.model.rates).", ""]
    all_rows, parts = [], []
    for k in a.kinds:
        t, md = table(rows, k, a.I, slow)
        all_rows += t
        parts.append(md)
    verdict = all(r["ok"] for r in all_rows)
    text = "\n".join(head + ["\n\n".join(parts), "",
                             f"**{'Holds' if verdict else 'Does not hold'}**: every difference below the seed scatter: "
                             f"{verdict}.", "", "Wall time per run (s, mean): " + ", ".join(
                                 f"{k} I={I:.3g}: {g.wall_s.mean():.0f}" for (k, I), g in rows.groupby(["kind", "I"]))])
    (a.out / f"{name}.md").write_text(text + "\n")
    (a.out / f"{name}.json").write_text(json.dumps(
        {"I": a.I, "I_slow": slow, "n": a.n, "seeds": a.seeds, "eps": a.eps, "mu_prep": a.mu_prep,
         "holds": verdict, "figures": all_rows}, indent=1))
    print(text)
    return 0 if verdict else 1


if __name__ == "__main__":
    raise SystemExit(main())
