"""Which contact law gives the lab's stiffness exponent?  E01 ∝ p′0^n across confining pressures.

The KFS drained tests give n = 0.59 (dense), 0.74 (medium) and 0.97 (loose) for the secant
modulus at 0.1 % axial strain (../shared/kfsdb/stiffness_exponents.csv); the thesis baseline
(linear contact, Ec = 200 MPa) gives 0.05-0.26.  Two candidate causes:

* the contact law's own exponent: a Hertz contact, kn ∝ δ^½, gives an elastic n = 1/3
  (Goddard 1990, Proc. R. Soc. A 430: 105-131), plus what contact recruitment adds;
* the stiffness number κ = Ec/p′ (for the linear law kn/(d p′) ∝ Ec/p′): E01 is a secant
  modulus at 0.1 %, far past the elastic range, so it mixes contact deformation (∝ Ec, n → 0)
  with frictional rearrangement (∝ p′ for rigid grains, n → 1).  Quartz grains are some
  300 times stiffer than Ec = 200 MPa, so the lab sits much nearer the rigid-grain limit.

Same clouds, same preparation friction, four pressures, several contact laws; E01 and n per
law (features.secant_modulus_MPa, features.stiffness_exponent).

    python3 analysis/stiffness_exponent.py --out analysis/results/stiffness_exponent

writes ``runs.csv`` (one row per run), ``exponents.csv`` (n per law with its standard error)
and ``exponents.png``.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lammps_triax.discrepancy.features import (curve_from_history, secant_modulus_MPa,  # noqa: E402
                                               stiffness_exponent)
from lammps_triax.runs.runner import run_spec  # noqa: E402
from lammps_triax.model.specs import Compress, Drained, Equilibrate, Material, Numerics, Output, RunSpec, Sample  # noqa: E402

#: contact laws compared: name -> Material changes
LAWS = {
    "linear Ec 200 MPa (thesis)": {},
    "linear Ec 2 GPa": {"Ec": 2e9},
    "linear Ec 20 GPa": {"Ec": 20e9},
    "Hertz, as stiff as the thesis at 200 kPa": {"normal_model": "hertz", "hertz_p_ref": 200e3},
    "Hertz, as stiff as Ec 2 GPa at 200 kPa": {"normal_model": "hertz", "hertz_p_ref": 200e3, "Ec": 2e9},
    # the rough-contact extension (model.contact.contact_modulus): Ec (p′0/200 kPa)^m, the thesis's at 200 kPa
    "rough contacts m = 0.5, as stiff as the thesis at 200 kPa": {"stiffness_exponent": 0.5, "stiffness_p_ref": 200e3},
    "rough contacts m = 1, as stiff as the thesis at 200 kPa": {"stiffness_exponent": 1.0, "stiffness_p_ref": 200e3},
}
P0S_KPA = (50.0, 100.0, 200.0, 400.0)
E01_STRAIN = 0.001


def spec_for(law: str, p0_kPa: float, seed: int, n: int, mu_prep: float, inertial_number: float) -> RunSpec:
    return e01_spec(f"s{seed}_p{p0_kPa:g}", dataclasses.replace(Material(), **LAWS[law]), p0_kPa, seed, n, mu_prep,
                    inertial_number)


def e01_spec(name: str, material: Material, p0_kPa: float, seed: int, n: int, mu_prep: float,
             inertial_number: float) -> RunSpec:
    """A run for E01 at p′0: the suite's fast compression, equilibrate, drained shear to 3 × 0.1 %."""
    return RunSpec(name=name, material=material,
                   sample=Sample(n=n, seed=seed, p0=p0_kPa * 1e3, mu_prep=mu_prep),
                   stages=(Compress(gain=8.0, max_rate=8.0), Equilibrate(),
                           Drained(inertial_number=inertial_number, eps_a_end=3 * E01_STRAIN)),
                   numerics=Numerics(), output=Output(history_every=10))


def slug(law: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in law).strip("_")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "analysis" / "results" / "stiffness_exponent")
    ap.add_argument("--runs", type=Path, default=None, help="run folders (default OUT/runs, not committed)")
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--mu-prep", type=float, default=0.1)
    ap.add_argument("--inertial-number", type=float, default=2.5e-4,
                    help="shear at I/4 of the checked 1e-3: E01 is read at 0.1 %% strain, just after the start")
    ap.add_argument("--laws", nargs="*", default=list(LAWS))
    args = ap.parse_args(argv)
    runs = args.runs or args.out / "runs"
    rows = []
    for law in args.laws:
        for seed in args.seeds:
            for p0 in P0S_KPA:
                spec = spec_for(law, p0, seed, args.n, args.mu_prep, args.inertial_number)
                folder = runs / slug(law) / spec.name
                t0 = time.perf_counter()
                rec = run_spec(spec, folder, resume=True, progress=False) if not (folder / "run.json").exists() \
                    else __import__("json").loads((folder / "run.json").read_text())
                h = pd.read_csv(folder / "history.csv", comment="#")
                curve = curve_from_history(h, "drained")
                e0 = float(h[h.stage == "equilibrate"]["e"].iloc[-1])
                rows.append({"law": law, "seed": seed, "p0_kPa": p0, "e0": e0,
                             "E01_MPa": secant_modulus_MPa(curve, E01_STRAIN), "status": rec["status"],
                             "wall_s": round(time.perf_counter() - t0, 1)})
                print(rows[-1], flush=True)
    df = pd.DataFrame(rows)
    old = args.out / "runs.csv"
    if old.exists():       # the rows of the laws not run now stay (each law's runs are independent)
        kept = pd.read_csv(old)
        kept = kept[~kept["law"].isin(args.laws)]
        df = pd.concat([kept, df], ignore_index=True)
        df["law"] = pd.Categorical(df["law"], [law for law in LAWS if law in set(df["law"])], ordered=True)
        df = df.sort_values(["law", "seed", "p0_kPa"], kind="stable").astype({"law": str})
    args.out.mkdir(parents=True, exist_ok=True)
    df.to_csv(args.out / "runs.csv", index=False)
    fits = []
    for law, g in df.groupby("law", sort=False):
        mean = g.groupby("p0_kPa")["E01_MPa"].mean()
        f = stiffness_exponent(list(g["p0_kPa"]), list(g["E01_MPa"]))
        fits.append({"law": law, "n": round(f.n, 3), "n_se": round(f.n_se, 3), "E01_at_100kPa_MPa": round(f.E_ref, 1),
                     **{f"E01_{p:g}kPa_MPa": round(float(mean[p]), 1) for p in mean.index},
                     "e0_mean": round(float(g["e0"].mean()), 3), "runs": len(g)})
    fit = pd.DataFrame(fits)
    fit.to_csv(args.out / "exponents.csv", index=False)
    print(fit.to_string(index=False))
    _figure(df, args.out / "exponents.png")
    return 0


def _figure(df: pd.DataFrame, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    lab = pd.read_csv(ROOT.parent / "shared" / "kfsdb" / "stiffness_exponents.csv")
    lab = lab[(lab["modulus"] == "E01") & lab["group"].str.match(r"(loose|medium|dense) ")]
    fig, ax = plt.subplots(figsize=(6.0, 4.5))
    for law, g in df.groupby("law", sort=False):
        m = g.groupby("p0_kPa")["E01_MPa"].mean()
        f = stiffness_exponent(list(g["p0_kPa"]), list(g["E01_MPa"]))
        ax.loglog(m.index, m.values, "o-", label=f"DEM {law}: n = {f.n:.2f}")
    for (_, r), ls in zip(lab.iterrows(), (":", "--", "-.")):
        p = np.array([50.0, 400.0])
        ax.loglog(p, r["E_ref_at_100kPa_MPa"] * (p / 100.0) ** r["n"], "k", ls=ls, lw=1.0,
                  label=f"KFS lab, {r['group'].split()[0]} ({r['tests'].split()[0]}-{r['tests'].split()[-1]}): "
                        f"n = {r['n']:.2f}")
    ax.set_xticks(P0S_KPA, [f"{p:g}" for p in P0S_KPA])
    ax.set_yticks((20, 50, 100, 200, 500), ("20", "50", "100", "200", "500"))
    ax.minorticks_off()
    ax.set_xlabel("p′0 (kPa)")
    ax.set_ylabel("E01, secant at ε_a = 0.1 % (MPa)")
    ax.legend(fontsize=6.5, loc="upper left")
    ax.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
