"""Does ``fix box/relax`` + ``minimize`` prepare the frictionless (μ_prep = 0) packing faster than the
dynamic stress servo, and is it the same packing?  (issue 21, item 6)

For each seed, the same cloud (periodic, n spheres, the default material) is compressed to
p′0 = 200 kPa with μ_prep = 0 in three ways:

* ``servo``: the package's compress stage (the programs' protocol, gain 2 /s, cap 1 /s);
* ``servo_fast``: the suite's and the quick program's compress stage (gain and cap 8 /s);
* ``box_relax_<min_style>``: ``fix box/relax iso p0`` and ``minimize`` from the same cloud
  (the package's setup, then the minimizer instead of the compress stage), for each min_style
  that accepts box/relax, with remap x (the affine kinematics' ``fix external`` callback is a
  dynamics fix).

Recorded per run: the pressure, void ratio, Z, Zm reached, the contact-normal fabric anisotropy
(deviator norm of ⟨n⊗n⟩ over contacts, from the positions), the steps or minimizer
iterations, the wall time and the minimizer's stopping criterion and energies as LAMMPS logs them.

    python3 analysis/box_relax.py --n 300 --seeds 1 2 3 --out analysis/results/box_relax
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lammps_triax.lammps.driver import LammpsSession  # noqa: E402
from lammps_triax.lammps.plan import build_plan  # noqa: E402
from lammps_triax.model.specs import Compress, Numerics, Output, RunSpec, Sample  # noqa: E402

P0 = 200e3


def spec_for(n: int, seed: int, stage: Compress, remap: str = "affine") -> RunSpec:
    return RunSpec(name=f"br_s{seed}", sample=Sample(n=n, mu_prep=0.0, seed=seed, p0=P0), stages=(stage,),
                   numerics=Numerics(remap=remap), output=Output(history_every=1000))


def fabric_anisotropy(lmp) -> tuple[float, int]:
    """Deviator norm √(3/2 F′:F′) of F = ⟨n⊗n⟩ over touching pairs (minimum image), and the contact count."""
    nlocal = lmp.extract_global("nlocal")
    x = lmp.numpy.extract_atom("x")[:nlocal, :3].copy()
    r = lmp.numpy.extract_atom("radius")[:nlocal].copy()
    box = lmp.extract_box()
    L = np.array(box[1]) - np.array(box[0])
    d = x[:, None, :] - x[None, :, :]
    d -= L * np.round(d / L)
    dist = np.linalg.norm(d, axis=2)
    touch = np.triu(dist < (r[:, None] + r[None, :]), 1)
    n = d[touch] / dist[touch][:, None]
    F = np.einsum("ki,kj->ij", n, n) / len(n)
    dev = F - np.trace(F) / 3 * np.eye(3)
    return float(np.sqrt(1.5 * np.sum(dev * dev))), int(touch.sum())


def measure(session, t0: float, extra: dict) -> dict:
    session.execute("run 0 post no")
    a, contacts = fabric_anisotropy(session.lmp)
    return {"p_kPa": session.var("p") / 1e3, "e": session.var("e"), "Z": session.var("Z"), "Zm": session.var("Zm"),
            "fabric_anisotropy": a, "contacts": contacts, "wall_s": time.perf_counter() - t0, **extra}


def servo(n: int, seed: int, folder: Path, fast: bool) -> dict:
    st = Compress(gain=8.0, max_rate=8.0) if fast else Compress()
    plan = build_plan(spec_for(n, seed, st))
    s = LammpsSession(plan, folder)
    t0 = time.perf_counter()
    s.setup()
    res = s.run_stage(plan.stages[0])
    out = measure(s, t0, {"steps": res.steps})
    s.close()
    return out


MIN_STATS = re.compile(r"Stopping criterion = (.*)\n\s*Energy initial, next-to-last, final =\s*\n\s*(\S+)\s+(\S+)\s+(\S+)"
                       r"[\s\S]*?Iterations, force evaluations = (\d+) (\d+)")


def box_relax(n: int, seed: int, folder: Path, min_style: str, maxiter: int = 20000) -> dict:
    plan = build_plan(spec_for(n, seed, Compress(), remap="x"))
    s = LammpsSession(plan, folder)
    t0 = time.perf_counter()
    s.setup()
    cmds = [f"fix br all box/relax iso {P0:g} vmax 0.001", f"min_style {min_style}",
            f"minimize 0.0 1e-8 {maxiter} {10 * maxiter}"]
    out = {"commands": cmds}
    try:
        for c in cmds:
            s.execute(c)
    except Exception as exc:  # noqa: BLE001 - the LAMMPS message is the result
        out["error"] = str(exc).strip().splitlines()[0]
        s.close()
        return out
    log = (folder / "log.lammps").read_text()
    m = list(MIN_STATS.finditer(log))[-1]
    out.update(stopping=m.group(1).strip(), energy_initial=float(m.group(2)), energy_final=float(m.group(4)),
               iterations=int(m.group(5)), force_evaluations=int(m.group(6)))
    s.execute("compute pe_pair all pair granular\nthermo_style custom step pe c_pe_pair")
    s.execute("run 0 post no")
    out["pair_granular_energy"] = float(s.lmp.extract_compute("pe_pair", 0, 0))
    out = measure(s, t0, out)
    s.close()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--min-styles", nargs="+", default=["cg", "sd", "fire"])
    ap.add_argument("--out", type=Path, default=ROOT / "analysis/results/box_relax")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    work = a.out / "work"
    rows = []
    warnings.simplefilter("ignore")
    for seed in a.seeds:
        for name, fn in [("servo", lambda f: servo(a.n, seed, f, False)),
                         ("servo_fast", lambda f: servo(a.n, seed, f, True))] + \
                        [(f"box_relax_{m}", lambda f, m=m: box_relax(a.n, seed, f, m)) for m in a.min_styles]:
            folder = work / f"{name}_s{seed}"
            folder.mkdir(parents=True, exist_ok=True)
            r = {"method": name, "seed": seed, "n": a.n, **fn(folder)}
            print(json.dumps(r), flush=True)
            rows.append(r)
    (a.out / "box_relax.json").write_text(json.dumps({"command": " ".join(["python3", "analysis/box_relax.py"]
                                                                          + (argv or sys.argv[1:])),
                                                      "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
