"""Prepare in serial, shear on 2 ranks: does the rank-count bias of analysis/mpi_vs_serial.py
come from the preparation?

For each seed a program (compress, equilibrate, drained) runs serially; a copy of its run folder
with the drained stage marked unfinished is resumed with ``mpirun -np 2 python -m lammps_triax
run --resume``, so both shear the same equilibrated packing.  Prints q, p′, eps_v at 1, 2, 5 %
for both and the paired differences (mean ± se over seeds); writes OUT/mpi_shear_only.md.

    python3 analysis/mpi_shear_only.py --out runs/mpi_shear_only          # 1000 spheres, 4 seeds
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from lammps_triax.lammps.mpi import mpi_env, mpirun_executable
from lammps_triax.model.record import RunRecord
from mpi_vs_serial import figures      # the same figures as the whole-deck comparison

PROGRAM = """name = "m"
sample = {{ n = {n}, mu_prep = {mu}, seed = {seed} }}
output = {{ history_every = 500 }}
[[stages]]
kind = "compress"
[[stages]]
kind = "equilibrate"
[[stages]]
kind = "drained"
rate = {rate}
eps_a_end = {eps}
"""


def run(cmd, **kw):
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed: {r.stderr[-1500:]}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--mu-prep", type=float, default=0.0)
    ap.add_argument("--rate", type=float, default=0.5)
    ap.add_argument("--eps", type=float, default=0.052)
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in a.seeds:
        prog = a.out / f"m{seed}.toml"
        prog.write_text(PROGRAM.format(seed=seed, n=a.n, mu=a.mu_prep, rate=a.rate, eps=a.eps))
        serial = a.out / f"s{seed}_serial"
        if not serial.exists():
            run([sys.executable, "-m", "lammps_triax", "run", str(prog), "--out", str(serial), "--quiet"])
        (run_dir,) = [p.parent for p in serial.glob("*/*/run.json")]
        par = a.out / f"s{seed}_np2"
        if not par.exists():
            shutil.copytree(serial, par)
            pdir = par / run_dir.relative_to(serial)
            rec = RunRecord.from_directory(pdir)
            rec.replace(status="failed", reason="shear stage to be redone on 2 ranks", stages=rec.stages[:2]).write(pdir)
            (pdir / "stage3_drained.restart").unlink(missing_ok=True)
            run([mpirun_executable(), "-np", "2", sys.executable, "-m", "lammps_triax", "run", str(prog), "--out",
                 str(par), "--resume", "--quiet"], env=mpi_env())
        for ranks, root in ((1, serial), (2, par)):
            rows.append({"seed": seed, "ranks": ranks, **figures(root / run_dir.relative_to(serial))})
        print(f"seed {seed}: " + ", ".join(f"{k} {rows[-2][k]:.4g}/{rows[-1][k]:.4g}" for k in rows[-1] if "@" in k),
              flush=True)
    df = pd.DataFrame(rows)
    df.to_csv(a.out / "mpi_shear_only.csv", index=False)
    cols = [c for c in df.columns if "@" in c]
    s1, s2 = (df[df.ranks == r].set_index("seed")[cols] for r in (1, 2))
    d = s2 - s1
    se = (lambda x: x.std(ddof=1) / np.sqrt(len(x))) if len(s1) > 1 else (lambda x: float("nan"))
    L = [f"{a.n} spheres, μ_prep {a.mu_prep}, prepared serially, drained at {a.rate} /s on 1 and on 2 ranks; "
         f"{len(s1)} seeds", "", "| figure | 1 rank | 2 ranks | 2 − 1 (paired) |", "|---|---|---|---|"]
    for c in cols:
        L.append(f"| {c} | {s1[c].mean():.4g} | {s2[c].mean():.4g} | {d[c].mean():+.3g} ± {se(d[c]):.2g} |")
    (a.out / "mpi_shear_only.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
