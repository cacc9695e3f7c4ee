"""What closes the dense strength and dilatancy gap?  Friction against rolling resistance over its
full range, drained to 25 % at 200 kPa, against TMD8 (medium) and TMD23 (dense).

The lab's dense peak friction angle and its angle at the end of drained shear are 4-6° and
4-6° above the thesis model's (the KFS issue).  Rolling resistance is the usual stand-in for
grain shape (Wensrich & Katterfeld 2012, Powder Technol. 217: 409-417; Rorato et al. 2021,
Int. J. Numer. Anal. Methods Geomech. 45: 1029-1049, map it to sphericity): its moment cap
η·r̄·Fn and its stiffness kr = β·ks·r1r2.  With the thesis's β = 0.05 the rolling spring is so
soft that it rarely reaches its cap before the contact slides, so η alone does little; this
study measures β and η over 0.05-1 together, and the friction coefficient as the other lever.

    python3 analysis/strength_dilatancy.py --out analysis/results/strength_dilatancy

writes ``runs.csv`` (features per run: φ_peak, φ at the end, the most dilative rate, ε_v at
the end, e0), ``summary.csv`` (mean ± standard error over seeds against the lab) and
``summary.png``.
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

from lammps_triax.discrepancy.features import curve_from_history, drained_features  # noqa: E402
from lammps_triax.runs.runner import run_spec  # noqa: E402
from lammps_triax.lammps.driver import RunFailed  # noqa: E402
from lammps_triax.model.specs import Compress, Drained, Equilibrate, Material, Numerics, Output, RunSpec, Sample  # noqa: E402

#: contact laws compared: name -> Material changes (the shearing friction is material.friction)
LAWS = {
    "thesis (mu 0.34, beta 0.05, eta 0.25)": {},
    "mu 0.51 (Molina)": {"friction": 0.51},
    "beta 0.3, eta 0.25": {"beta": 0.3},
    "beta 1, eta 0.25": {"beta": 1.0},
    "beta 0.3, eta 0.5": {"beta": 0.3, "eta": 0.5},
    "beta 1, eta 0.5": {"beta": 1.0, "eta": 0.5},
    "beta 1, eta 1": {"beta": 1.0, "eta": 1.0},
    "mu 0.51, beta 1, eta 0.5": {"friction": 0.51, "beta": 1.0, "eta": 0.5},
}
#: the lab tests and the preparation friction that gives their relative density in the thesis
#: model (the committed medium KFS study's matching: TMD8 0.16, TMD23 0.025)
TESTS = {"TMD8": 0.16, "TMD23": 0.025}
FEATURES = ("phi_peak_deg", "phi_cs_deg", "dil_min", "eps_v_end", "eps_a_at_eta_peak")
#: the same quantities in the lab's characteristics.csv (ε in %, there)
LAB = {"phi_peak_deg": "phi_peak_deg", "phi_cs_deg": "phi_end_deg", "dil_min": "dil_min",
       "eps_v_end": "epsv_end_pct", "eps_a_at_eta_peak": "eps1_at_etapeak_pct"}


def spec_for(law: str, mu_prep: float, seed: int, n: int, eps_end: float, inertial_number: float) -> RunSpec:
    return RunSpec(name=f"s{seed}", material=dataclasses.replace(Material(), **LAWS[law]),
                   sample=Sample(n=n, seed=seed, p0=200e3, mu_prep=mu_prep),
                   stages=(Compress(), Equilibrate(), Drained(inertial_number=inertial_number, eps_a_end=eps_end)),
                   # the thesis programs' guard: dense samples sheared to 25 % reach p' near 1 MPa, where
                   # overlaps of 0.15 r are still physical (the guard is a check; it changes no number)
                   numerics=Numerics(max_overlap=0.3), output=Output(history_every=200))


def slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text).strip("_")


def lab_values(test: str) -> dict:
    c = pd.read_csv(ROOT.parent / "shared" / "kfsdb" / "characteristics.csv").set_index("test_id").loc[test]
    out = {k: float(c[v]) for k, v in LAB.items()}
    out["eps_v_end"] /= 100.0          # % -> fraction, as the simulation's
    out["eps_a_at_eta_peak"] /= 100.0
    out["e0"] = float(c["e0"])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "analysis" / "results" / "strength_dilatancy")
    ap.add_argument("--runs", type=Path, default=None, help="run folders (default OUT/runs, not committed)")
    ap.add_argument("--n", type=int, default=400)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--eps-end", type=float, default=0.25)
    ap.add_argument("--inertial-number", type=float, default=1e-3, help="the checked I (lammps_triax.model.rates)")
    ap.add_argument("--laws", nargs="*", default=list(LAWS))
    args = ap.parse_args(argv)
    runs = args.runs or args.out / "runs"
    rows = []
    for test, mu_prep in TESTS.items():
        for law in args.laws:
            for seed in args.seeds:
                spec = spec_for(law, mu_prep, seed, args.n, args.eps_end, args.inertial_number)
                folder = runs / test / slug(law) / spec.name
                done = folder / "run.json"
                if not (done.exists() and json.loads(done.read_text()).get("status") == "complete"):
                    try:
                        run_spec(spec, folder, force=True, progress=False)
                    except RunFailed as exc:        # recorded in the table, never dropped silently
                        rows.append({"test": test, "law": law, "seed": seed, "failed": str(exc)})
                        print(rows[-1], flush=True)
                        continue
                h = pd.read_csv(folder / "history.csv", comment="#")
                f = drained_features(curve_from_history(h, "drained")).as_dict()
                rows.append({"test": test, "law": law, "seed": seed,
                             "e0": float(h[h.stage == "equilibrate"]["e"].iloc[-1]),
                             **{k: f[k] for k in FEATURES}})
                print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()}, flush=True)
    df = pd.DataFrame(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    df.to_csv(args.out / "runs.csv", index=False)
    if "failed" in df:
        print(f"{df['failed'].notna().sum()} runs failed (runs.csv: failed); left out of the means")
        df = df[df["failed"].isna()]
    summary = []
    for (test, law), g in df.groupby(["test", "law"], sort=False):
        lab = lab_values(test)
        row = {"test": test, "law": law, "seeds": len(g)}
        for k in ("e0", *FEATURES):
            row[k] = float(g[k].mean())
            row[f"{k}_se"] = float(g[k].std(ddof=1) / np.sqrt(len(g))) if len(g) > 1 else float("nan")
            row[f"{k}_lab"] = lab[k]
        summary.append(row)
    s = pd.DataFrame(summary)
    s.to_csv(args.out / "summary.csv", index=False, float_format="%.4g")
    cols = ["test", "law", "e0", "phi_peak_deg", "phi_peak_deg_lab", "phi_cs_deg", "phi_cs_deg_lab", "dil_min",
            "dil_min_lab", "eps_v_end", "eps_v_end_lab"]
    print(s[cols].to_string(index=False, float_format=lambda x: f"{x:.3g}"))
    _figure(s, args.out / "summary.png")
    return 0


def _figure(s: pd.DataFrame, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2), sharey=True)
    laws = list(dict.fromkeys(s["law"]))
    y = np.arange(len(laws))
    for ax, (k, label) in zip(axes, (("phi_peak_deg", "φ′ peak (°)"), ("phi_cs_deg", "φ′ at the end, 23-25 % (°)"),
                                     ("dil_min", "max. dilatancy dε_v/dε_a (-)"))):
        for j, (test, g) in enumerate(s.groupby("test", sort=False)):
            g = g.set_index("law").loc[laws]
            ax.errorbar(g[k], y + 0.15 * (j - 0.5), xerr=1.96 * g[f"{k}_se"], fmt="o", ms=4, label=test, color=f"C{j}")
            ax.axvline(g[f"{k}_lab"].iloc[0], color=f"C{j}", ls="--", lw=1)
        ax.set_xlabel(label)
        ax.grid(True, lw=0.3)
    axes[0].set_yticks(y, laws, fontsize=7)
    axes[0].legend(title="dashed: lab", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
