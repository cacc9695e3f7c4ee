"""Does an exponent that follows the packing give the lab's fall of n with density?  E01 ∝ p′0^n
of loose and dense packings under three contact laws.

The KFS drained tests give n = 0.97 (loose), 0.74 (medium), 0.59 (dense) for the secant modulus
at 0.1 % (../shared/kfsdb/stiffness_exponents.csv).  One rough-contact exponent m (Ec (p′0/p_ref)^m,
model.contact) raises n in every group alike; the full study's needs (analysis/results/kfs_full/needs)
asked for m 1.28, 0.79 and 0.57 in the three groups.  The candidate ``packing_stiffness_exponent``
takes m(I_D) = m + s (1 − I_D) at the relative density the specimen stands for (contact
recruitment).  Here: the same clouds prepared loose and dense (the preparation frictions and the
relative densities the full study matched for its loose and dense groups), four pressures, and

* the linear contact (the thesis's Ec = 200 MPa);
* rough contacts, one m for both packings;
* rough contacts with the packing slope s (m(I_D) at each packing's I_D).

Each law's n per packing by least squares over its runs (features.stiffness_exponent), beside
two numbers computed apart from the rough runs: the lab's n of the loose and dense groups, and
n ≈ 1 − (1 − m)(1 − n_linear), the interpolation between the linear contact of the same packing
(m = 0) and m = 1, where Ec/p′0 is the same at every pressure and dimensional analysis gives n = 1
(``n_interpolated``; analysis/results/stiffness_exponent found it within 0.01 at m = 0.5).

    python3 analysis/packing_stiffness_exponent.py --out analysis/results/packing_stiffness_exponent --jobs 2

writes ``runs.csv`` (one row per run), ``exponents.csv`` (n per law and packing with its standard
error) and ``exponents.png``.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "analysis"))

from lammps_triax.discrepancy.features import curve_from_history, secant_modulus_MPa, stiffness_exponent  # noqa: E402
from lammps_triax.model.contact import at_density  # noqa: E402
from lammps_triax.model.specs import Material, RunSpec  # noqa: E402
from lammps_triax.workflows.sweep import run_specs  # noqa: E402
from stiffness_exponent import E01_STRAIN, P0S_KPA, e01_spec, slug  # noqa: E402  (analysis/stiffness_exponent.py)

#: packings: name -> (preparation friction, the relative density it stands for); the full KFS study's
#: matched values (analysis/results/kfs_full/diagnosis.json, tests): loose TMD1-5 μ_prep 0.31-0.41 at
#: I_D 0.15-0.25, dense TMD16-25 μ_prep 0.02-0.065 at I_D 0.78-0.95
PACKINGS = {"loose": (0.36, 0.21), "dense": (0.035, 0.85)}
M_ROUGH, SLOPE = 0.4, 1.1     # about what the full study's needs ask for (m 0.57 dense, 1.28 loose)
P_REF = 200e3


#: contact laws compared: name -> Material changes (the slope's law is taken per packing in :func:`spec_for`)
LAWS = {"linear Ec 200 MPa (thesis)": {},
        f"rough contacts m = {M_ROUGH:g}": {"stiffness_p_ref": P_REF, "stiffness_exponent": M_ROUGH},
        f"rough contacts m = {M_ROUGH:g} + packing slope s = {SLOPE:g}":
            {"stiffness_p_ref": P_REF, "stiffness_exponent": M_ROUGH, "stiffness_exponent_slope": SLOPE}}


def spec_for(law: str, packing: str, p0_kPa: float, seed: int, n: int, inertial_number: float) -> RunSpec:
    mu_prep, rd = PACKINGS[packing]
    material = at_density(dataclasses.replace(Material(), **LAWS[law]), rd)
    return e01_spec(f"{slug(law)}_{packing}_s{seed}_p{p0_kPa:g}", material, p0_kPa, seed, n, mu_prep, inertial_number)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "analysis" / "results" / "packing_stiffness_exponent")
    ap.add_argument("--runs", type=Path, default=None, help="run folders (default OUT/runs, not committed)")
    ap.add_argument("--n", type=int, default=400)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--inertial-number", type=float, default=2.5e-4,
                    help="shear at I/4 of the checked 1e-3: E01 is read at 0.1 %% strain, just after the start")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    keys = [(law, pk, seed, p0) for law in LAWS for pk in PACKINGS for seed in a.seeds for p0 in P0S_KPA]
    specs = [spec_for(law, pk, p0, seed, a.n, a.inertial_number) for law, pk, seed, p0 in keys]
    results = run_specs(specs, a.runs or a.out / "runs", jobs=a.jobs)
    rows = []
    for (law, pk, seed, p0), sp, r in zip(keys, specs, results):
        if not r.ok:
            print(f"failed: {sp.name}: {r.error.splitlines()[0] if r.error else r.status}", flush=True)
            continue
        h = pd.read_csv(Path(r.folder) / "history.csv", comment="#")
        rows.append({"law": law, "packing": pk, "rd": PACKINGS[pk][1], "m_run": sp.material.stiffness_exponent,
                     "seed": seed, "p0_kPa": p0, "e0": float(h[h.stage == "equilibrate"]["e"].iloc[-1]),
                     "E01_MPa": secant_modulus_MPa(curve_from_history(h, "drained"), E01_STRAIN), "status": r.status})
    df = pd.DataFrame(rows)
    a.out.mkdir(parents=True, exist_ok=True)
    df.to_csv(a.out / "runs.csv", index=False)
    fits = []
    for (law, pk), g in df.groupby(["law", "packing"], sort=False):
        f = stiffness_exponent(list(g["p0_kPa"]), list(g["E01_MPa"]))
        mean = g.groupby("p0_kPa")["E01_MPa"].mean()
        fits.append({"law": law, "packing": pk, "rd": PACKINGS[pk][1], "m_run": float(g["m_run"].iloc[0]),
                     "n": round(f.n, 3), "n_se": round(f.n_se, 3),
                     **{f"E01_{p:g}kPa_MPa": round(float(mean[p]), 1) for p in mean.index},
                     "e0_mean": round(float(g["e0"].mean()), 3), "runs": len(g)})
    fit = pd.DataFrame(fits)
    lin = fit[fit.law == next(iter(LAWS))].set_index("packing")["n"]
    fit["n_interpolated"] = [round(1 - (1 - r.m_run) * (1 - lin[r.packing]), 3) for r in fit.itertuples()]
    fit.to_csv(a.out / "exponents.csv", index=False)
    print(fit.to_string(index=False))
    print(f"{len(specs)} runs ({sum(r.status == 'reused' for r in results)} reused), "
          f"{time.perf_counter() - t0:.0f} s wall with --jobs {a.jobs}")
    _figure(df, a.out / "exponents.png")
    return 0


def _figure(df: pd.DataFrame, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    lab = pd.read_csv(ROOT.parent / "shared" / "kfsdb" / "stiffness_exponents.csv")
    lab = lab[(lab["modulus"] == "E01") & lab["group"].str.match(r"(loose|dense) ")]
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.5), sharey=True)
    for ax, pk in zip(axes, PACKINGS):
        for law, g in df[df.packing == pk].groupby("law", sort=False):
            m = g.groupby("p0_kPa")["E01_MPa"].mean()
            f = stiffness_exponent(list(g["p0_kPa"]), list(g["E01_MPa"]))
            ax.loglog(m.index, m.values, "o-", label=f"DEM {law}: n = {f.n:.2f}")
        r = lab[lab["group"].str.startswith(pk)].iloc[0]
        p = np.array([50.0, 400.0])
        ax.loglog(p, r["E_ref_at_100kPa_MPa"] * (p / 100.0) ** r["n"], "k--", lw=1.0,
                  label=f"KFS lab, {pk} group: n = {r['n']:.2f}")
        ax.set_title(f"{pk}: μ_prep {PACKINGS[pk][0]:g}, I_D {PACKINGS[pk][1]:g}", fontsize=9)
        ax.set_xticks(P0S_KPA, [f"{p:g}" for p in P0S_KPA])
        ax.minorticks_off()
        ax.set_xlabel("p′0 (kPa)")
        ax.legend(fontsize=6.5, loc="upper left")
        ax.grid(True, which="both", lw=0.3)
    axes[0].set_yticks((10, 20, 50, 100, 200), ("10", "20", "50", "100", "200"))
    axes[0].set_ylabel("E01, secant at ε_a = 0.1 % (MPa)")
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
