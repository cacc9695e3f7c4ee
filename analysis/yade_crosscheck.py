"""YADE cross-check on full-size samples: 1000 spheres, dense and loose, periodic, several seeds.

Each sample is prepared in LAMMPS (compress, equilibrate), then the same state is sheared
drained and undrained in YADE and in LAMMPS, with the default kinematics (numerics.remap =
"affine") and, as the evidence for that default, with fix deform remap x and remap v.  One
packing is chaotic, so the figures are compared as means over the seeds.

Tolerances (stated before measuring; lammps_triax.yade.compare.TOLERANCES has all of them):
initial stiffness (secant to 0.1 %) within 2 %, q at 1, 2, 5 % within 5 % (or 2 kPa), eps_v at
5 % within 0.3 % absolute, Z at start within 2 %; q at 10 % within 7.5 %, eps_v at 1 and 2 %
within 0.3 %, at 10 % within 0.5 % absolute, peak q within 5 %, its strain within 2 %, Z at the
end within 3 %.

    python3 analysis/yade_crosscheck.py --out runs/yade_crosscheck            # ~2 h on one core
    python3 analysis/yade_crosscheck.py --n 300 --seeds 1 --eps 0.03 --out runs/yc   # a quick look

Writes OUT/per_seed.csv, OUT/means.csv and OUT/means.md (the table of the issue note) and one
overlay figure per sample and stage (all seeds; kPa and %).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from lammps_triax.io import atomic_write_text
from lammps_triax.model.specs import Compress, Drained, Equilibrate, Output, RunSpec, Sample, Undrained
from lammps_triax.yade import compare, harness

#: name -> preparation friction (the quick program's loose and dense samples)
SAMPLES = {"dense": 0.0, "loose": 0.51}


def spec_for(name: str, seed: int, n: int, rate: float, eps: float, eps_u: float,
             boundary: str = "periodic") -> RunSpec:
    tag = "" if boundary == "periodic" else f"_{boundary}"
    return RunSpec(name=f"{name}{tag}_s{seed}", sample=Sample(n=n, seed=seed, mu_prep=SAMPLES[name], boundary=boundary),
                   stages=(Compress(), Equilibrate(), Drained(rate=rate, eps_a_end=eps),
                           Undrained(rate=rate, eps_a_end=eps_u)),
                   output=Output(history_every=1000))


def run(out: Path, n: int, seeds, rate: float, eps: float, eps_u: float, remaps,
        boundary: str = "periodic") -> pd.DataFrame:
    rows = []
    for name in SAMPLES:
        for seed in seeds:
            spec = spec_for(name, seed, n, rate, eps, eps_u, boundary)
            print(f"{spec.name}: n = {n}, rate {rate} 1/s, drained to {100 * eps:g} %, undrained to "
                  f"{100 * eps_u:g} %", flush=True)
            for r in harness.check_run(spec, out / spec.name, remaps=remaps):
                hs = {code: compare.read(p, r.initial) for code, p in r.lammps.items()}
                hs["yade"] = compare.read(r.yade)
                for code, h in hs.items():
                    rows.append({"sample": name if boundary == "periodic" else f"{name} ({boundary})", "seed": seed,
                                 "stage": r.stage.split("_", 1)[1], "code": code,
                                 **compare.figures(h)})
    return pd.DataFrame(rows)


def means_table(per_seed: pd.DataFrame) -> pd.DataFrame:
    """Mean over seeds of every figure, then the comparison against YADE's mean."""
    figs = [c for c in per_seed.columns if c not in ("sample", "seed", "stage", "code")]
    mean = per_seed.groupby(["sample", "stage", "code"], sort=False)[figs].mean().reset_index()
    n = per_seed["seed"].nunique()
    rows = [{"run": f"{r['sample']} (mean of {n} seed{'s' if n > 1 else ''})", "stage": r["stage"], "code": r["code"],
             **{f: r[f] for f in figs}} for _, r in mean.iterrows()]
    return compare.table(rows)


def overlays(out: Path, per_seed: pd.DataFrame) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    paths = []
    names = sorted({d.name.rsplit("_s", 1)[0] for d in out.iterdir() if d.is_dir() and "_s" in d.name})
    for name in names:
        for stage in ("drained", "undrained"):
            fig, ax = plt.subplots(1, 2, figsize=(10, 4))
            for d in sorted(out.glob(f"{name}_s*")):
                init = compare_initial(d)
                tag = next(iter(sorted(d.glob(f"yade_*_{stage}"))), None)
                if tag is None:
                    continue
                base = tag.name[len("yade_"):]
                curves = {"yade": compare.read(tag / "history.csv")}
                for lam in sorted(d.glob(f"lammps_{base}*")):
                    code = lam.name[len(f"lammps_{base}"):].lstrip("_") or "walls"
                    curves[code] = compare.read(lam / "history.csv", init)
                for code, h in curves.items():
                    color = {"yade": "k", "affine": "tab:blue", "x": "tab:red", "v": "tab:green",
                             "walls": "tab:blue"}.get(code)
                    lab = ("YADE" if code == "yade" else f"LAMMPS {code}") if d.name.endswith("_s1") else None
                    ax[0].plot(100 * h.eps_a, h.q_kPa, color=color, lw=1.8 if code == "yade" else 1.0, label=lab)
                    if stage == "drained":
                        ax[1].plot(100 * h.eps_a, 100 * h.eps_v, color=color, lw=1.8 if code == "yade" else 1.0)
                    else:
                        ax[1].plot(h.p_kPa, h.q_kPa, color=color, lw=1.8 if code == "yade" else 1.0)
            ax[0].set(xlabel="axial strain eps_a (%)", ylabel="q (kPa)")
            ax[1].set(xlabel="axial strain eps_a (%)" if stage == "drained" else "p′ (kPa)",
                      ylabel="eps_v (%) (contraction +)" if stage == "drained" else "q (kPa)")
            for a in ax:
                a.grid(alpha=0.3)
            ax[0].legend(fontsize=8)
            fig.suptitle(f"{name}, {stage}: YADE vs LAMMPS, every seed")
            fig.tight_layout()
            p = out / f"overlay_{name}_{stage}.png"
            fig.savefig(p, dpi=120)
            plt.close(fig)
            paths.append(p)
    return paths


def compare_initial(run_dir: Path) -> dict:
    import json
    st = json.loads((run_dir / "export" / "state.json").read_text())
    return {k: st[k] for k in ("p_kPa", "q_kPa", "Z")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/yade_crosscheck"))
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--rate", type=float, default=0.5, help="axial strain rate (1/s); 0.5: I ≈ 5.6e-4")
    ap.add_argument("--eps", type=float, default=0.11, help="end of the drained stage (axial strain)")
    ap.add_argument("--eps-undrained", type=float, default=0.055,
                    help="end of the undrained stage (a dense sample reaches p′ ≈ 1.6 MPa at 10 %%, where "
                         "overlaps pass numerics.max_overlap)")
    ap.add_argument("--remaps", nargs="*", default=["x", "v"], help="LAMMPS kinematics besides the default")
    ap.add_argument("--boundary", choices=("periodic", "walls"), default="periodic",
                    help="walls: rigid frictionless walls (no cell kinematics: --remaps is ignored)")
    ap.add_argument("--tables-only", action="store_true", help="rebuild the tables from OUT/per_seed.csv")
    a = ap.parse_args(argv)
    if harness.yade_executable() is None:
        print("yade is not installed (apt-get install -y yade)", file=sys.stderr)
        return 2
    a.out.mkdir(parents=True, exist_ok=True)
    if a.tables_only:
        per_seed = pd.read_csv(a.out / "per_seed.csv")
    else:
        per_seed = run(a.out, a.n, a.seeds, a.rate, a.eps, a.eps_undrained, tuple(a.remaps), a.boundary)
        per_seed.to_csv(a.out / "per_seed.csv", index=False)
    tab = means_table(per_seed)
    tab.to_csv(a.out / "means.csv", index=False)
    atomic_write_text(a.out / "means.md", compare.markdown(tab))
    print(compare.markdown(tab))
    for p in overlays(a.out, per_seed):
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
