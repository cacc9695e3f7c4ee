"""Peak memory of the dump analysis with 100 and with 1000 frames: it must not grow with the run.

Makes (once) a run whose isotropic compression is dumped every ``--every`` steps (300 spheres,
~1200 frames), then analyses the first 100 and the first 1000 frames of that stage with
:func:`lammps_triax.postprocess.run.analyse_stage`, each in a fresh process, and reports the
process's peak resident set size (``ru_maxrss``) and its RSS right after the imports.

    python analysis/memory_flat.py --out runs/memory_flat
    python analysis/memory_flat.py --out runs/memory_flat --frames 100 1000 3000
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import json, resource, sys, time
from lammps_triax.postprocess.run import analyse_stage, stage_dumps, time_step, run_record
import MDAnalysis.analysis.base, pandas  # imported before the baseline is taken
def rss_kib():
    with open("/proc/self/status") as f:
        return next(int(l.split()[1]) for l in f if l.startswith("VmRSS:"))
run, frames = sys.argv[1], int(sys.argv[2])
sd = stage_dumps(run)[0]
base = rss_kib()
t0 = time.perf_counter()
df = analyse_stage(sd, dt=time_step(run_record(run)), stop=frames)
print(json.dumps({"frames": len(df), "baseline_rss_MiB": base / 1024,
                  "peak_rss_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "wall_s": time.perf_counter() - t0}))
"""


def make_run(folder: Path, n: int, every: int) -> Path:
    from lammps_triax.runs.runner import run_spec
    from lammps_triax.model.specs import Compress, Output, RunSpec, Sample
    if (folder / "run.json").exists() and json.loads((folder / "run.json").read_text()).get("status") == "complete":
        return folder
    spec = RunSpec(name="memory_flat", sample=Sample(n=n, mu_prep=0.3), stages=(Compress(),),
                   output=Output(history_every=every, dump_every=every, restart_each_stage=False))
    run_spec(spec, folder, progress=False, force=True)
    return folder


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("runs/memory_flat"))
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--every", type=int, default=50)
    ap.add_argument("--frames", type=int, nargs="+", default=[100, 1000])
    args = ap.parse_args(argv)
    run = make_run(args.out / "run", args.n, args.every)
    dumps = sorted(run.glob("dump.*"))
    print(f"run {run}: {sum(p.stat().st_size for p in dumps) / 2**20:.0f} MiB of dumps")
    results = []
    for frames in args.frames:
        out = subprocess.run([sys.executable, "-c", CHILD, str(run), str(frames)], capture_output=True, text=True,
                             check=True)
        res = json.loads(out.stdout.strip().splitlines()[-1])
        results.append(res)
        print(f"{res['frames']:6d} frames: peak RSS {res['peak_rss_MiB']:.1f} MiB "
              f"(after imports {res['baseline_rss_MiB']:.1f} MiB), {res['wall_s']:.1f} s")
    (args.out / "memory_flat.json").write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
