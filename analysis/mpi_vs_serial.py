"""Serial against 2-rank decks, over seeds: are the curves statistically the same?

One packing is chaotic: with 2 MPI ranks the floating-point sums run in another order and the
trajectory leaves the serial one within a few thousand steps, so the test is on means over
seeds, not on one curve.  For each seed the same spec is exported once and the deck run with
``lmp`` (1 rank) and ``mpirun -np 2 lmp``; the script prints q, p′, eps_v at 1, 2, 5 % (mean ± se
over seeds for each, and the mean paired difference ± its se) and the wall time of each deck.

    python3 analysis/mpi_vs_serial.py --out runs/mpi_vs_serial                 # 1000 spheres, 4 seeds
    python3 analysis/mpi_vs_serial.py --n 300 --seeds 1 2 --out runs/mpi_quick

Writes OUT/mpi_vs_serial.csv (per seed) and OUT/mpi_vs_serial.md (the table).
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

from lammps_triax.runs.export import collect, export_run, run_deck
from lammps_triax.postprocess.history import read_history, shear_figures
from lammps_triax.model.specs import Compress, Drained, Equilibrate, Material, Numerics, Output, RunSpec, Sample

STRAINS = (0.01, 0.02, 0.05)


def spec_for(n: int, seed: int, rate: float, eps: float, mu_prep: float, beta: float = 0.05,
             remap: str = "affine") -> RunSpec:
    return RunSpec(name=f"mpi_s{seed}", material=Material(beta=beta), sample=Sample(n=n, seed=seed, mu_prep=mu_prep),
                   numerics=Numerics(remap=remap),
                   stages=(Compress(), Equilibrate(), Drained(rate=rate, eps_a_end=eps)),
                   output=Output(history_every=500))


def figures(folder: Path) -> dict:
    return shear_figures(read_history(folder), "drained", STRAINS)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--rate", type=float, default=0.5)
    ap.add_argument("--eps", type=float, default=0.05)
    ap.add_argument("--mu-prep", type=float, default=0.0)
    ap.add_argument("--beta", type=float, default=0.05, help="rolling stiffness factor (0: no rolling resistance)")
    ap.add_argument("--remap", default="affine", choices=("affine", "x", "v"), help="periodic-cell kinematics")
    ap.add_argument("--serial-jobs", type=int, default=1, help="serial decks run side by side first (faster; "
                    "their wall times then share the machine)")
    a = ap.parse_args(argv)
    def deck(seed: int, np_: int) -> Path:
        d = a.out / f"s{seed}_np{np_}"
        if not (d / "run.json").exists():
            export_run(spec_for(a.n, seed, a.rate, a.eps + 0.002, a.mu_prep, a.beta, a.remap), d)
            t0 = time.perf_counter()
            r = run_deck(d, np=np_)
            wall = time.perf_counter() - t0
            if r.returncode != 0:
                raise SystemExit(f"{d}: deck failed ({r.returncode}): {r.stdout[-500:]} {r.stderr[-500:]}")
            (d / "wall_s.txt").write_text(f"{wall:.2f}\n")
            collect(d)
        return d

    if a.serial_jobs > 1:  # the serial decks side by side first (their wall times then share the machine)
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(a.serial_jobs) as ex:
            list(ex.map(lambda s: deck(s, 1), a.seeds))
    rows = []
    for seed in a.seeds:
        for np_ in (1, 2):
            d = deck(seed, np_)
            wall = float((d / "wall_s.txt").read_text())
            rows.append({"seed": seed, "ranks": np_, "wall_s": wall, **figures(d)})
            print(f"seed {seed}, {np_} rank(s): {wall:.0f} s, " + ", ".join(f"{k} {v:.4g}" for k, v in rows[-1].items()
                                                                        if "@" in k), flush=True)
    df = pd.DataFrame(rows)
    df.to_csv(a.out / "mpi_vs_serial.csv", index=False)
    cols = [c for c in df.columns if "@" in c]
    s1, s2 = (df[df.ranks == r].set_index("seed")[cols] for r in (1, 2))
    diff = s2 - s1
    k = len(s1)
    L = [f"{a.n} spheres, μ_prep {a.mu_prep}, β {a.beta}, remap {a.remap}, drained at {a.rate} /s; {k} seeds; mean ± se over seeds", "",
         "The 2-rank run prepares its own packing (a chaotic process: another realisation of the same", 
         "preparation), so the two columns are independent samples: the last column is the difference of",
         "the means with se = √(se1² + se2²) (Welch); the paired column is kept for comparison.", "",
         "| figure | 1 rank | 2 ranks | 2 − 1 (paired) | relative | 2 − 1 (means, Welch) |", "|---|---|---|---|---|---|"]
    for c in cols:
        m1, m2, md = s1[c].mean(), s2[c].mean(), diff[c].mean()
        se = lambda x: x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else float("nan")
        rel = f"{100 * md / m1:+.1f} % ± {100 * se(diff[c]) / abs(m1):.1f} %" if not c.startswith("eps_v") else ""
        sw = float(np.hypot(se(s1[c]), se(s2[c])))
        welch = f"{100 * md / m1:+.1f} % ± {100 * sw / abs(m1):.1f} %" if not c.startswith("eps_v") else f"{md:+.3g} ± {sw:.2g}"
        L.append(f"| {c} | {m1:.4g} ± {se(s1[c]):.2g} | {m2:.4g} ± {se(s2[c]):.2g} | {md:+.3g} ± {se(diff[c]):.2g} | {rel} "
                 f"| {welch} |")
    w1, w2 = df[df.ranks == 1].wall_s, df[df.ranks == 2].wall_s
    L += ["", f"wall time per deck: 1 rank {w1.mean():.1f} s, 2 ranks {w2.mean():.1f} s "
              f"(speed-up {w1.mean() / w2.mean():.2f}); load average at the end {os.getloadavg()[0]:.2f}"]
    (a.out / "mpi_vs_serial.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
