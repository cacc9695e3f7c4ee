"""Rate study: how much the undrained stress path depends on the axial strain rate.

The same sample (1000 spheres, periodic, p′0 = 200 kPa, μ_prep = 0.105, the study's value for
TMU2 in Table 3.11; here it gives e0 = 0.650, a dense, dilative sample; serial runs are
deterministic and the history interval is the same, so every rate starts from the identical
packing) sheared
undrained to ``--eps`` at each rate; prints p′ and q at 2 % and 5 % axial strain, the largest
inertial number of the quasi-static rows and the wall time, and writes ``rate_study.csv``
and ``rate_study.png`` (q–ε_a and q–p′) into ``--out``.

    python analysis/rate_study_undrained.py --out runs/rate_study                  # 0.08, 0.02, 0.005 /s
    python analysis/rate_study_undrained.py --n 300 --rates 0.08 0.02 --out runs/rs # reduced

I = ε̇ d50 √(ρ/p′) is 9e-5 at 0.08 /s and 200 kPa (the study's Table 3.2); the run time grows
as 1/rate (0.005 /s: about 2.6 million steps for 5 %, an hour on a shared core).

Measured (1000 spheres, e0 = 0.650, remap x): at 2 % p′ = 259.9 / 260.3 / 260.6 kPa and
q = 243.4 / 243.3 / 243.3 kPa for 0.08 / 0.02 / 0.005 /s; at 5 % p′ = 417.2 / 411.7 / 406.3 and
q = 431.3 / 424.0 / 416.9 kPa (0.08 /s is 2.7 % and 3.5 % above 0.005 /s, 0.02 /s 1.3 % and 1.7 %).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from lammps_triax.runs.runner import run_spec
from lammps_triax.postprocess.history import read_history
from lammps_triax.model.specs import Compress, Equilibrate, Numerics, Output, RunSpec, Sample, Undrained

STRAINS = (0.02, 0.05)


#: one history interval for every rate: the history rows evaluate 'compute pair/local' (the
#: unbalanced force), which perturbs the trajectory slightly, so a different interval would give
#: each rate a different packing after the same compression
HISTORY_EVERY = 700


def spec_for(rate: float, n: int, mu_prep: float, eps: float, remap: str) -> RunSpec:
    return RunSpec(name=f"rate_{rate:g}", sample=Sample(n=n, mu_prep=mu_prep),
                   stages=(Compress(), Equilibrate(), Undrained(rate=rate, eps_a_end=eps)),
                   numerics=Numerics(remap=remap), output=Output(history_every=HISTORY_EVERY))


def at(u: pd.DataFrame, eps: float, col: str) -> float:
    return float(np.interp(eps, u.eps_a, u[col])) if u.eps_a.iloc[-1] >= eps - 1e-5 else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--mu-prep", type=float, default=0.105)
    ap.add_argument("--rates", type=float, nargs="+", default=[0.08, 0.02, 0.005])
    ap.add_argument("--eps", type=float, default=0.05)
    ap.add_argument("--remap", default="x")
    ap.add_argument("--force", action="store_true")
    a = ap.parse_args(argv)
    rows, curves = [], {}
    for rate in a.rates:
        spec = spec_for(rate, a.n, a.mu_prep, a.eps, a.remap)
        folder = a.out / spec.name
        t0 = time.time()
        rec = run_spec(spec, folder, force=a.force, resume=not a.force, progress=False)
        h = read_history(folder)
        u = h[h.stage == "undrained"].reset_index(drop=True)
        curves[rate] = u
        row = {"rate": rate, "n": a.n, "e0": float(u.e.iloc[0]), "p0_kPa": float(u.p_kPa.iloc[0]),
               "eps_end": float(u.eps_a.iloc[-1]),
               "I_max_quasistatic": float(u.I[u.p_kPa > 20].max()), "wall_s": time.time() - t0,
               "status": rec["status"]}
        for eps in STRAINS:
            row[f"p_{eps * 100:g}pct_kPa"] = at(u, eps, "p_kPa")
            row[f"q_{eps * 100:g}pct_kPa"] = at(u, eps, "q_kPa")
        rows.append(row)
        print(", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()), flush=True)
    table = pd.DataFrame(rows)
    ref = table.iloc[-1]   # the slowest rate
    for eps in STRAINS:
        for c in ("p", "q"):
            col = f"{c}_{eps * 100:g}pct_kPa"
            table[f"{col}_vs_slowest_pct"] = 100 * (table[col] / ref[col] - 1)
    a.out.mkdir(parents=True, exist_ok=True)
    table.to_csv(a.out / "rate_study.csv", index=False)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    _plot(curves, a.out / "rate_study.png")
    return 0


def _plot(curves: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for rate, u in curves.items():
        ax1.plot(u.eps_a * 100, u.q_kPa, label=f"{rate:g} /s")
        ax2.plot(u.p_kPa, u.q_kPa, label=f"{rate:g} /s")
    ax1.set(xlabel="ε_a (%)", ylabel="q (kPa)")
    ax2.set(xlabel="p′ (kPa)", ylabel="q (kPa)")
    ax1.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    sys.exit(main())
