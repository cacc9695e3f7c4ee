"""Side-by-side cost of two checkouts of lammps_triax on the same runs (e.g. a template change).

Each repeat runs, in turn, the same spec with the package and templates of ``--old`` (a git
worktree or copy) and of this checkout, each in a fresh Python process; the histories must be
byte-identical (the change is a pure speed-up) or the script says so.  Prints and writes the
time per step of each (median, min) and the ratio of the medians; ``uptime`` before and after.

    git worktree add ../old HEAD~1
    python3 analysis/checkout_ab.py --old ../old --n 200 1000 --repeats 5 \
        --out analysis/results/servo_cache_ab.json
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: one run: compression from a cloud, re-equilibration and a short drained shear (the hidden-effect
#: study's stages, whose servo the kE cache of templates/kinematics.j2 serves), in a fresh process
RUN = r'''
import hashlib, json, sys, time
from pathlib import Path
from lammps_triax.runs.runner import run_spec
from lammps_triax.model.specs import Compress, Drained, Equilibrate, Output, RunSpec, Sample
n, out = int(sys.argv[1]), Path(sys.argv[2])
spec = RunSpec(name="ab", sample=Sample(n=n, mu_prep=0.2, p0=400e3, seed=1, cloud_solid_fraction=0.35),
               stages=(Compress(max_rate=4.0), Equilibrate(), Drained(rate=0.5, eps_a_end=float(sys.argv[3]))),
               output=Output(history_every=100))
t = time.perf_counter()
rec = run_spec(spec, out, progress=False)
wall = time.perf_counter() - t
steps = sum(s["steps"] for s in rec["stages"])
print(json.dumps({"wall_s": wall, "steps": steps, "us_per_step": 1e6 * wall / steps,
                  "history_sha1": hashlib.sha1((out / "history.csv").read_bytes()).hexdigest()}))
'''


def _one(tree: Path, n: int, eps: float, folder: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    p = subprocess.run([sys.executable, "-c", RUN, str(n), str(folder), str(eps)], cwd=tree, env=env,
                       capture_output=True, text=True)
    if p.returncode:
        raise RuntimeError(f"run in {tree} failed:\n{p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def _commit(tree: Path) -> str:
    """The checkout's git commit (short), with "+changes" if it has uncommitted ones."""
    git = ["git", "-C", str(tree)]
    head = subprocess.run(git + ["rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(git + ["status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True).stdout
    return head + ("+changes" if dirty.strip() else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, type=Path, help="the other checkout (its lammps_triax/ and templates/)")
    ap.add_argument("--n", type=int, nargs="+", default=[200])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--eps", type=float, default=0.04, help="axial strain of the drained stage")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    uptime = [subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()]
    res = {"old": _commit(a.old), "new": _commit(ROOT), "repeats": a.repeats, "cases": []}
    with tempfile.TemporaryDirectory() as d:
        for n in a.n:
            times = {"old": [], "new": []}
            shas = set()
            for r in range(a.repeats):
                for tag, tree in (("old", a.old), ("new", ROOT)):
                    one = _one(tree, n, a.eps, Path(d) / f"{tag}{n}_{r}")
                    times[tag].append(one["us_per_step"])
                    shas.add(one["history_sha1"])
                    print(f"N = {n}, repeat {r}, {tag}: {one['us_per_step']:.1f} us/step ({one['steps']} steps)", flush=True)
            med = {k: statistics.median(v) for k, v in times.items()}
            case = {"n": n, "steps": one["steps"], "us_per_step": times,
                    "median": med, "min": {k: min(v) for k, v in times.items()},
                    "ratio_new_old_median": med["new"] / med["old"], "same_history": len(shas) == 1}
            res["cases"].append(case)
            print(f"N = {n}: old {med['old']:.1f}, new {med['new']:.1f} us/step (medians), new/old "
                  f"{case['ratio_new_old_median']:.3f}; histories {'identical' if len(shas) == 1 else 'DIFFER'}")
    uptime.append(subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    res["uptime"] = uptime
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(res, indent=1) + "\n")
    return 0 if all(c["same_history"] for c in res["cases"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
