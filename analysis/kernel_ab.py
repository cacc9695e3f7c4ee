"""Side-by-side cost of the driver's affine-kinematics callback: numba kernel against numpy.

The same compression (N spheres from a cloud to 50 kPa, periodic cell) is run in turn with the
compiled kernel (lammps_triax.lammps.kinematics.compiled_kernel) and with the numpy fallback
(affine_force), ``--repeats`` times each, in one process; the histories must be byte-identical.
Prints and writes the time per step and the time spent in the callback per step (median, min).

    python3 analysis/kernel_ab.py --n 200 1000 --repeats 5 --out analysis/results/kernel_ab.json
"""
from __future__ import annotations

import argparse
import filecmp
import json
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from lammps_triax.lammps import driver, kinematics
from lammps_triax.runs.runner import run_spec
from lammps_triax.model.specs import Compress, Output, RunSpec, Sample


def _spec(n: int) -> RunSpec:
    return RunSpec(name="kernel_ab", sample=Sample(n=n, cloud_solid_fraction=0.35, p0=50e3, mu_prep=0.045, seed=1),
                   stages=(Compress(max_rate=4.0),), output=Output(history_every=100))


def _one(spec, folder: Path, kernel) -> tuple[float, float]:
    made = []
    attach = kinematics.attach

    def spy(lmp, ctx):
        cb = attach(lmp, ctx)
        if cb is not None:
            cb._kernel = kernel          # None: numpy's affine_force
            made.append(cb)
        return cb

    driver.kinematics.attach = spy
    try:
        rec = run_spec(spec, folder, force=True, progress=False)
    finally:
        driver.kinematics.attach = attach
    st = rec["stages"][0]
    return 1e6 * st["wall_s"] / st["steps"], 1e6 * sum(c.seconds for c in made) / st["steps"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[200, 1000])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    kernel = kinematics.compiled_kernel()
    if kernel is None:
        raise SystemExit("numba is not installed: nothing to compare")
    z = np.zeros((2, 3))
    kernel(z, z, z, np.ones(2), np.zeros(3), np.zeros(3), np.zeros(3), 0.2, 1e-6, 0.0, 0.0, z.copy())  # compile
    res = {"uptime_before": subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip(), "cases": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for n in a.n:
            spec = _spec(n)
            t = {"numba": [], "numpy": []}
            for _ in range(a.repeats):
                for name, k in (("numpy", None), ("numba", kernel)):
                    t[name].append(_one(spec, Path(tmp) / f"{n}_{name}", k))
            same = filecmp.cmp(Path(tmp) / f"{n}_numpy" / "history.csv", Path(tmp) / f"{n}_numba" / "history.csv",
                               shallow=False)
            case = {"identical_history": same}
            for name, v in t.items():
                case[name] = {"step_us": [round(s, 1) for s, _ in v], "callback_us": [round(c, 1) for _, c in v],
                              "step_us_median": statistics.median(s for s, _ in v),
                              "callback_us_median": statistics.median(c for _, c in v)}
            case["step_ratio_numba_over_numpy"] = case["numba"]["step_us_median"] / case["numpy"]["step_us_median"]
            res["cases"][str(n)] = case
            print(f"N = {n}: step {case['numpy']['step_us_median']:.1f} -> {case['numba']['step_us_median']:.1f} us "
                  f"(x{case['step_ratio_numba_over_numpy']:.2f}); callback {case['numpy']['callback_us_median']:.1f} "
                  f"-> {case['numba']['callback_us_median']:.1f} us; identical history: {same}")
    res["uptime_after"] = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    res["taken"] = time.strftime("%Y-%m-%d %H:%M")
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
