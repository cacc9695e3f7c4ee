"""Per-job start-up cost of the executor's isolated job process: forked from the preloaded fork
server (default) against a fresh interpreter (LAMMPS_TRIAX_NO_FORKSERVER=1), side by side.

    python3 analysis/executor_fork.py [--jobs 2] [--n 12] > analysis/results/executor_fork/table.md

Each job (lammps_triax.workflows.isolation.probe) imports what a run imports and reports the CPU
seconds its own process has used: the start-up cost every run pays before LAMMPS starts.
"""
import argparse
import os
import platform
import statistics
import subprocess
import sys
import time

CODE = """
import json, sys, time
from lammps_triax.workflows.executor import Executor, Job
from lammps_triax.workflows.isolation import probe
n, jobs = int(sys.argv[1]), int(sys.argv[2])
with Executor(jobs, progress=False, say=lambda *a: None) as ex:
    ex.run([Job(probe, label="warm")] * jobs)      # cluster and fork servers up
    t0 = time.perf_counter()
    outs = ex.run_all([Job(probe, label=f"p{i}") for i in range(n)], "probe")
    print(json.dumps({"wall_s": time.perf_counter() - t0, "cpu_s": [o["cpu_s"] for o in outs]}))
"""


def measure(n: int, jobs: int, fork: bool) -> dict:
    import json
    env = dict(os.environ)
    env.pop("LAMMPS_TRIAX_NO_FORKSERVER", None)
    if not fork:
        env["LAMMPS_TRIAX_NO_FORKSERVER"] = "1"
    out = subprocess.run([sys.executable, "-c", CODE, str(n), str(jobs)], env=env, capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args()
    rows = {True: [], False: []}
    for _ in range(a.repeats):          # interleaved, so that the machine's load hits both alike
        for fork in (False, True):
            rows[fork].append(measure(a.n, a.jobs, fork))
    print(f"# executor job start-up: {a.n} probe jobs on {a.jobs} workers, {a.repeats} interleaved repeats")
    print(f"machine: {platform.node()} ({os.cpu_count()} cores), {time.strftime('%Y-%m-%d %H:%M')}\n")
    print("| job process | CPU s per job (median) | wall s for the batch (median) |")
    print("|---|---|---|")
    med = {}
    for fork in (False, True):
        cpu = statistics.median(c for r in rows[fork] for c in r["cpu_s"])
        wall = statistics.median(r["wall_s"] for r in rows[fork])
        med[fork] = (cpu, wall)
        print(f"| {'forked from the preloaded fork server' if fork else 'fresh interpreter'} | {cpu:.3f} | {wall:.2f} |")
    print(f"\nratio fresh / forked: CPU per job {med[False][0] / med[True][0]:.0f}x, batch wall {med[False][1] / med[True][1]:.1f}x")


if __name__ == "__main__":
    main()
