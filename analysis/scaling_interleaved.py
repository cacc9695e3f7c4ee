"""Time per particle-step at N = 1000 and 125,000 measured side by side: the bench's scaling
script (lammps_triax.workflows.bench._SCALE_SCRIPT: the compressed 1000-sphere packing replicated k×k×k,
drained loading) run interleaved, k = 1 and k = 5 in turn, ``--repeats`` times, one rank.

The bench's scaling section times each size once; under load its ratio moves (1.84× with bin
at load 1.8, 200 steps).  Interleaving gives a ratio both sizes saw under the same conditions.

    python analysis/scaling_interleaved.py --neigh bin --repeats 3 --out analysis/results/scaling
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from lammps_triax.workflows import bench


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--neigh", default="bin", choices=["bin", "nsq"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, nargs=2, default=(4000, 1000), help="steps at k = 1 and k = 5")
    ap.add_argument("--out", type=Path, default=Path("analysis/results/scaling"))
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        w = Path(tmp)
        spec = bench.prepare_packing(w)
        (w / "spec.json").write_text(json.dumps(spec.to_dict()))
        (w / "scale.py").write_text(bench._SCALE_SCRIPT)
        rows = []
        uptime_before = bench._uptime()
        for rep in range(a.repeats):
            for k, steps in zip((1, 5), a.steps):
                out = w / f"r_{k}_{rep}.json"
                subprocess.run([sys.executable, str(w / "scale.py"), str(w), str(w / "spec.json"), str(k), str(steps),
                                a.neigh, str(out)], check=True)
                r = json.loads(out.read_text())
                rows.append({"repeat": rep, "k": k, "n": r["n"], "steps": r["steps"],
                             "us_per_particle_step": 1e6 * r["wall_s"] / (r["n"] * r["steps"]),
                             "bytes_per_particle": 1024 * r["peak_rss_kB"] / r["n"]})
                print(json.dumps(rows[-1]), flush=True)
    t = {k: [r["us_per_particle_step"] for r in rows if r["k"] == k] for k in (1, 5)}
    res = {"neigh": a.neigh, "repeats": a.repeats, "rows": rows, "machine": bench.machine(),
           "uptime_before": uptime_before, "uptime_after": bench._uptime(),
           "ratio_median": statistics.median(t[5]) / statistics.median(t[1]), "ratio_min": min(t[5]) / min(t[1])}
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / f"scaling_interleaved_{a.neigh}.json").write_text(json.dumps(res, indent=1))
    print(f"N = {rows[1]['n']} against {rows[0]['n']} ({a.neigh}): time per particle-step x{res['ratio_median']:.2f} "
          f"(medians), x{res['ratio_min']:.2f} (best of {a.repeats})")


if __name__ == "__main__":
    main()
