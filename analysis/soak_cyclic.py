"""Soak test: a long undrained cyclic triaxial run (≥ 1e6 steps) with its memory sampled.

A multi-hour program must not grow in memory: this runs ``lammps-triax run`` on a dense
sample cycled at a small stress ratio (so that it keeps cycling instead of liquefying), in a
child process, samples the child's resident set size (VmRSS from /proc) every ``--interval``
seconds together with the step it has reached (last row of history.csv), and stops it with
SIGTERM once it has run ``--steps`` steps (the run then records status 'failed', reason
'terminated by SIGTERM', which also exercises that path).  Outputs in ``OUT/``:

* ``rss.csv``  — wall time (s), step, VmRSS (MiB);
* ``soak.json`` — the figures: RSS at the start of the cyclic stage, its maximum and end,
  the least-squares slope over the cyclic stage (MiB per million steps), reversals, speed;
* ``rss.png``  — RSS against step.

    python analysis/soak_cyclic.py --out runs/soak            # 300 spheres, 1.2e6 steps
    python analysis/soak_cyclic.py --n 1000 --steps 2e6 --out runs/soak1000
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

PROGRAM = """
name = "soak"
description = "soak: dense sample, undrained cyclic triaxial at CSR {csr}, kept cycling"
[sample]
n = {n}
mu_prep = 0.0
[output]
history_every = 1000
[[stages]]
kind = "compress"
[[stages]]
kind = "equilibrate"
[[stages]]
kind = "cyclic"
q_amp = {q_amp}
rate = {rate}
max_cycles = 100000
stop_on = ["eps_da"]
eps_da_liq = 0.2
leg_max_strain = 0.3
"""


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def last_step(history: Path) -> int:
    """Step of the last data row of history.csv (0 before the first)."""
    try:
        with open(history, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return 0
    for line in reversed(lines[1:] if len(lines) > 1 else lines):
        head = line.split(",", 1)[0]
        if head.isdigit():
            return int(head)
    return 0


def slope_per_million(steps, rss) -> float:
    import numpy as np
    s, r = np.asarray(steps, float), np.asarray(rss, float)
    if len(s) < 3 or s.max() == s.min():
        return float("nan")
    return float(np.polyfit(s / 1e6, r, 1)[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--steps", type=float, default=1.2e6, help="steps of the cyclic stage before SIGTERM")
    ap.add_argument("--csr", type=float, default=0.075, help="cyclic stress ratio q_amp/(2 p′0)")
    ap.add_argument("--rate", type=float, default=0.2, help="axial strain rate (1/s)")
    ap.add_argument("--interval", type=float, default=1.0, help="seconds between RSS samples")
    ap.add_argument("--out", type=Path, default=Path("runs/soak"))
    args = ap.parse_args(argv)

    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    prog = out / "soak.toml"
    from lammps_triax.io import atomic_write_text as _w
    _w(prog, PROGRAM.format(n=args.n, csr=args.csr, q_amp=2 * args.csr * 200e3, rate=args.rate))
    run_dir = out / "soak" / "soak"
    history = run_dir / "history.csv"
    cmd = [sys.executable, "-m", "lammps_triax", "run", str(prog), "--out", str(out), "--quiet", "--force"]
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t0 = time.time()
    samples = []            # (wall_s, step, rss_MiB)
    cyclic_start = None     # step at which the cyclic stage began
    target = None
    try:
        while child.poll() is None:
            step = last_step(history)
            try:
                samples.append((time.time() - t0, step, rss_mib(child.pid)))
            except OSError:
                break
            if cyclic_start is None and history.exists() and "# stage 3:" in history.read_text():
                cyclic_start = step
                target = cyclic_start + int(args.steps)
            if target is not None and step >= target:
                child.send_signal(signal.SIGTERM)
                break
            time.sleep(args.interval)
        log = child.communicate(timeout=120)[0]
    finally:
        if child.poll() is None:
            child.kill()
    from lammps_triax.io import atomic_output, atomic_write_json, atomic_write_text
    atomic_write_text(out / "rss.csv", "wall_s,step,rss_MiB\n" + "".join(f"{t:.2f},{s},{r:.2f}\n" for t, s, r in samples))

    rec = json.loads((run_dir / "run.json").read_text())
    cyc = [x for x in samples if cyclic_start is not None and x[1] >= cyclic_start and x[1] > 0]
    import pandas as pd
    rev = run_dir / "stage3_reversals.csv"
    n_rev = len(pd.read_csv(rev)) if rev.exists() else 0
    steps_done = (cyc[-1][1] - cyclic_start) if cyc else 0
    summary = {
        "n": args.n, "csr": args.csr, "rate": args.rate, "status": rec.get("status"), "reason": rec.get("reason"),
        "cyclic_steps": steps_done, "reversals": n_rev, "cycles": n_rev // 2,
        "wall_s_cyclic": (cyc[-1][0] - cyc[0][0]) if cyc else None,
        "steps_per_s_cyclic": steps_done / (cyc[-1][0] - cyc[0][0]) if len(cyc) > 1 else None,
        "rss_MiB_start_of_cyclic": cyc[0][2] if cyc else None,
        "rss_MiB_max_cyclic": max(x[2] for x in cyc) if cyc else None,
        "rss_MiB_end": cyc[-1][2] if cyc else None,
        "rss_MiB_max_whole_run": max(x[2] for x in samples) if samples else None,
        "rss_slope_MiB_per_1e6_steps": slope_per_million([x[1] for x in cyc], [x[2] for x in cyc]),
        "samples": len(samples), "lammps_triax_git": rec.get("versions", {}).get("lammps_triax_git"),
        "log_tail": log.strip().splitlines()[-3:] if log else [],
    }
    atomic_write_json(out / "soak.json", summary)
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot([x[1] / 1e6 for x in samples], [x[2] for x in samples], ".-", ms=2)
        if cyclic_start is not None:
            ax.axvline(cyclic_start / 1e6, color="0.6", ls="--", lw=1, label="cyclic stage starts")
            ax.legend(loc="lower right")
        ax.set_xlabel("step (millions)")
        ax.set_ylabel("RSS (MiB)")
        ax.set_title(f"soak: {args.n} spheres, {summary['cycles']} cycles")
        fig.tight_layout()
        with atomic_output(out / "rss.png") as tmp:
            fig.savefig(tmp, dpi=120)
    except ImportError:
        pass
    print(json.dumps({k: v for k, v in summary.items() if k != "log_tail"}, indent=1))
    return 0 if steps_done >= args.steps else 1


if __name__ == "__main__":
    sys.exit(main())
