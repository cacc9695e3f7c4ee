"""Benchmarks (figures, not tests): ``lammps-triax bench`` prints them and writes bench.json.

1. **Per-step cost, same problem** — one 1000-sphere periodic packing after compression, the
   same contact law and time step, the same drained shear for a fixed number of steps in
   (a) the Python-driven run, (b) its exported deck with ``lmp``, (c) YADE (``yade -j1``);
   each pinned to one core, interleaved a, b, c, a, b, c, ... and repeated; min and median of
   particle-steps per second, the ratio lammps_triax/YADE and the driver overhead a/b.
2. **Scaling** — the compressed packing replicated 1×, 2×2×2, 5×5×5 (1e3, 8e3, 1.25e5 spheres):
   time per particle-step (setup excluded: its first nsq neighbour build is O(N²)) and peak
   memory per particle (RSS of a separate process), 1 and 2 MPI ranks for the larger two.
3. **Time to solution** — wall time of whole programs (``--programs``), e.g. the thesis set.
4. **Sweep scaling** — the same sweep of 24 small runs (``sweep.run_specs``, nothing reused) in
   this process and on 1, 2, ... local Dask workers (``engine.executor``): wall time, speed-up and
   efficiency T1 / (k Tk) against one worker.

Timings on a shared machine are noisy: compare ratios measured side by side in one run.
``uptime`` is recorded before and after.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Optional

from lammps_triax.io import atomic_write_json, read_json
from lammps_triax.model.record import RunRecord
from lammps_triax.model.specs import Compress, Drained, Equilibrate, Output, RunSpec, Sample


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return ""


def machine() -> dict:
    info = {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(),
            "python": platform.python_version()}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                break
        info["mem_total_kB"] = int(next(l for l in Path("/proc/meminfo").read_text().splitlines()
                                        if l.startswith("MemTotal")).split()[1])
    except (OSError, StopIteration):
        pass
    return info


def _pin(cmd: list[str], core: int = 0) -> list[str]:
    return (["taskset", "-c", str(core)] + cmd) if shutil.which("taskset") else cmd


def _check(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    res = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[:6])} ... failed ({res.returncode}):\n{res.stdout[-1500:]}\n{res.stderr[-1500:]}")
    return res


def _clean_env(env: Optional[dict] = None) -> dict:
    """Environment for a child that is not part of this process's MPI job (YADE)."""
    env = dict(env or os.environ)
    for k in list(env):
        if k.startswith(("PMI_", "PMIX_", "MPI", "HYDRA_", "OMPI_")):
            env.pop(k)
    return env


def prepare_packing(folder: Path, n: int = 1000, seed: int = 1, mu_prep: float = 0.3) -> RunSpec:
    """A compressed periodic packing at 200 kPa (stage-2 restart in ``folder``)."""
    from lammps_triax.runs.runner import run_spec
    spec = RunSpec(name="bench", sample=Sample(n=n, seed=seed, mu_prep=mu_prep),
                   stages=(Compress(), Equilibrate()), output=Output(history_every=5000))
    if not ((folder / "run.json").exists() and RunRecord.from_directory(folder).get("status") == "complete"):
        run_spec(spec, folder, force=True, progress=False)
    return spec


def _shear_spec(spec: RunSpec, steps: int, rate: float = 0.08) -> tuple[RunSpec, float]:
    from lammps_triax.lammps.plan import build_plan
    plan = build_plan(spec)
    eps = steps * rate * plan.dt
    return replace(spec, stages=(Compress(), Equilibrate(), Drained(rate=rate, eps_a_end=eps))), plan.dt


_DRIVER_SCRIPT = r"""
import json, sys, time
from pathlib import Path
from lammps_triax.lammps.driver import LammpsSession
from lammps_triax.lammps.plan import build_plan
from lammps_triax.lammps.render import render_setup
from lammps_triax.model.specs import RunSpec
from lammps_triax.model.specs import run_spec_from_dict
folder, spec_json, out = sys.argv[1:4]
spec = run_spec_from_dict(json.loads(Path(spec_json).read_text()))
plan = build_plan(spec)
S = LammpsSession(plan, Path(folder), log_name="log.bench_driver")
S.ctx["restart_file"] = "stage2_equilibrate.restart"
S.ctx["restart_each_stage"] = False
S.execute(render_setup(plan, S.ctx))
t0 = time.perf_counter()
res = S.run_stage(plan.stages[2])
cb = S._kinematics.seconds if S._kinematics is not None else 0.0
Path(out).write_text(json.dumps({"wall_s": time.perf_counter() - t0, "steps": res.steps, "n": plan.n, "callback_s": cb}))
"""


def _deck_for(spec: RunSpec, folder: Path, profile: bool = False) -> Path:
    """A deck that reads the packing's restart and runs only the shear stage.

    ``profile``: the whole stage as one ``run`` with ``post yes``, so that LAMMPS prints its
    timing breakdown (Pair, Neigh, Comm, Modify, Output, Other) into the log."""
    from lammps_triax.lammps.plan import build_plan
    from lammps_triax.lammps.render import render_deck
    plan = build_plan(spec)
    plan.stages = plan.stages[2:]
    if profile:
        plan.stages[0].chunk = plan.stages[0].budget
    ctx = plan.context()
    ctx["restart_file"] = "stage2_equilibrate.restart"
    ctx["restart_each_stage"] = False
    text = render_deck(plan, ctx).replace('print "step,', '# print "step,')
    if profile:
        i = text.index(" post no\n", text.index("label loop_") - 400)  # the stage's first (here: only) chunk
        text = text[:i] + " post yes\n" + text[i + len(" post no\n"):]
    deck = folder / ("in.profile.lmp" if profile else "in.bench.lmp")
    deck.write_text(text)
    return deck


def _breakdown(log: Path) -> dict:
    """The 'MPI task timing breakdown' of the last run in a LAMMPS log: section -> % of the loop time."""
    out, on = {}, False
    for line in log.read_text().splitlines():
        if line.startswith("Section |"):
            out, on = {}, True
            continue
        if on:
            parts = [p.strip() for p in line.split("|")]
            if len(parts) == 6 and parts[0] and not parts[0].startswith("-"):
                out[parts[0]] = float(parts[5])
            elif not line.startswith("-") and line.strip():
                on = False
    return out


def profile(workdir: Path, n: int = 1000, steps: int = 20000, rate: float = 0.08) -> dict:
    """Hot spots of the drained shear: LAMMPS' breakdown of the deck, and the driver's Python share."""
    from lammps_triax.lammps.mpi import lmp_executable, mpi_env
    workdir.mkdir(parents=True, exist_ok=True)
    spec = prepare_packing(workdir, n)
    shear, _ = _shear_spec(spec, steps, rate)
    deck = _deck_for(shear, workdir, profile=True)
    env = mpi_env()
    _check(_pin([lmp_executable(), "-in", deck.name, "-log", "log.profile_deck", "-screen", "none", "-nocite"]),
           cwd=workdir, env=env)
    (workdir / "shear_spec.json").write_text(json.dumps(shear.to_dict()))
    (workdir / "driver.py").write_text(_DRIVER_SCRIPT)
    out = workdir / "driver_profile.json"
    _check(_pin([sys.executable, str(workdir / "driver.py"), str(workdir), str(workdir / "shear_spec.json"), str(out)]),
           env=env)
    d = json.loads(out.read_text())
    return {"n": n, "steps": steps, "deck_breakdown_pct": _breakdown(workdir / "log.profile_deck"),
            "driver_wall_s": d["wall_s"], "driver_callback_s": d["callback_s"],
            "driver_callback_pct": 100 * d["callback_s"] / d["wall_s"]}


def _yade_job(spec: RunSpec, folder: Path, steps: int, dt: float, rate: float) -> Optional[Path]:
    """The same packing (positions, radii, cell) and shear as a YADE job, or None without yade."""
    if not shutil.which("yade"):
        return None
    from lammps_triax.lammps.mpi import lammps_module
    L = lammps_module().lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    L.commands_list(["atom_modify map array", f"read_restart {folder / 'stage2_equilibrate.restart'}"])
    x = L.numpy.extract_atom("x")[: L.get_natoms()].copy()   # copies: the views die with L.close()
    r = L.numpy.extract_atom("radius")[: L.get_natoms()].copy()
    box = L.extract_box()
    L.close()
    lo = box[0]
    cell = [box[1][i] - box[0][i] for i in range(3)]
    m = spec.material
    job = {"cell": cell, "spheres": [[float(a - lo[0]) % cell[0], float(b - lo[1]) % cell[1],
                                      float(c - lo[2]) % cell[2], float(rr)] for (a, b, c), rr in zip(x, r)],
           "material": {"Ec": m.Ec, "nu_c": m.nu_c, "mu": m.friction, "beta": m.beta, "eta": m.eta, "rho": m.density},
           "damping": m.damping, "dt": dt,
           "stage": [{"kind": "isotropic", "p0_Pa": spec.sample.p0, "max_steps": 1, "output_every": 10**9},
                     {"kind": "drained", "p0_Pa": spec.sample.p0, "rate": rate, "eps_a_end": 1.0,
                      "max_steps": steps, "output_every": max(steps // 4, 1)}],
           "out_csv": "yade_bench.csv"}
    path = folder / "yade_bench.json"
    path.write_text(json.dumps(job))
    return path


def per_step(workdir: Path, n: int = 1000, steps: int = 20000, repeats: int = 3, rate: float = 0.08) -> dict:
    from lammps_triax.lammps.mpi import lmp_executable, mpi_env
    workdir.mkdir(parents=True, exist_ok=True)
    spec = prepare_packing(workdir, n)
    shear, dt = _shear_spec(spec, steps, rate)
    (workdir / "shear_spec.json").write_text(json.dumps(shear.to_dict()))
    (workdir / "driver.py").write_text(_DRIVER_SCRIPT)
    deck = _deck_for(shear, workdir)
    job = _yade_job(shear, workdir, steps, dt, rate)
    yade_script = Path(__file__).resolve().parents[1] / "yade" / "yade_triax.py"
    times: dict[str, list[float]] = {"driver": [], "deck": [], "yade": []}
    env = mpi_env()
    for _ in range(repeats):
        out = workdir / "driver_out.json"
        _check(_pin([sys.executable, str(workdir / "driver.py"), str(workdir), str(workdir / "shear_spec.json"),
                     str(out)]), env=env)
        times["driver"].append(json.loads(out.read_text())["wall_s"])
        t0 = time.perf_counter()
        _check(_pin([lmp_executable(), "-in", deck.name, "-log", "log.bench_deck", "-screen", "none", "-nocite"]),
               cwd=workdir, env=env)
        times["deck"].append(_loop_time(workdir / "log.bench_deck", fallback=time.perf_counter() - t0))
        if job is not None:
            _check(_pin(["yade", "-n", "-j1", "-x", str(yade_script), str(job)]), cwd=workdir, env=_clean_env())
            summ = read_json(workdir / "yade_bench.summary.json")
            times["yade"].append(_yade_shear_wall(summ))
    res = {"n": n, "steps": steps, "dt": dt, "repeats": repeats, "times_s": times}
    for k, v in times.items():
        if v:
            res[f"{k}_particle_steps_per_s_max"] = n * steps / min(v)
            res[f"{k}_particle_steps_per_s_median"] = n * steps / statistics.median(v)
    if times["yade"]:
        res["lammps_over_yade"] = res["deck_particle_steps_per_s_median"] / res["yade_particle_steps_per_s_median"]
        res["driver_over_yade"] = res["driver_particle_steps_per_s_median"] / res["yade_particle_steps_per_s_median"]
    res["driver_overhead"] = statistics.median(times["driver"]) / statistics.median(times["deck"]) - 1
    return res


def _loop_time(log: Path, fallback: float) -> float:
    """Sum of 'Loop time of X' lines of a LAMMPS log (the runs, without start-up and file writing)."""
    total = 0.0
    for line in log.read_text().splitlines():
        if line.startswith("Loop time of"):
            total += float(line.split()[3])
    return total or fallback


def _yade_shear_wall(summary: dict) -> float:
    stages = summary.get("stages") or []
    for st in stages:
        if st.get("kind") == "drained" or st.get("name") == "drained":
            return float(st.get("wall_s"))
    return float(summary.get("wall_s"))


_SCALE_SCRIPT = r"""
import json, resource, sys, time
from lammps_triax.lammps.mpi import lammps_module
from lammps_triax.lammps.plan import build_plan
from lammps_triax.lammps.render import render_setup
from lammps_triax.model.specs import run_spec_from_dict
from pathlib import Path
folder, spec_json, k, steps, neigh, out = sys.argv[1:7]
k, steps = int(k), int(steps)
spec = run_spec_from_dict(json.loads(Path(spec_json).read_text()))
plan = build_plan(spec)
# replicate refuses a restart's per-atom fixes (the contact history), so the packing goes through a
# data file: positions, velocities and spins as compressed, contact springs rebuilt from zero
data = str(Path(out).with_suffix(".data"))
L0 = lammps_module().lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
L0.commands_list(["atom_modify map array sort 0 0.0", "read_restart " + str(Path(folder) / "stage2_equilibrate.restart"),
                  "write_data " + data + " nocoeff"])
L0.close()
ctx = plan.context(); ctx["restart_file"] = None; ctx["data_file"] = data; ctx["neigh_style"] = neigh
L = lammps_module().lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
text = render_setup(plan, ctx)
# replicate the packing k x k x k right after reading it (IDs stay even: offsets are multiples of the max ID)
text = text.replace("read_data " + data, "read_data " + data + f"\nreplicate {k} {k} {k}")
L.commands_string(text)
L.commands_list(["fix load all deform/pressure 1 x pressure 200000 100 y pressure 200000 100 z erate -0.08 couple none normalize/pressure yes max/rate 1 remap x",
                 "fix_modify load press pv"])
t0 = time.perf_counter()
L.command("run 0")  # the first neighbour-list build: O(N^2) with nsq
setup = time.perf_counter() - t0
n = L.get_natoms()
t0 = time.perf_counter()
L.command(f"run {steps} pre no")
wall = time.perf_counter() - t0
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
Path(out).write_text(json.dumps({"n": n, "steps": steps, "wall_s": wall, "setup_s": setup, "peak_rss_kB": rss}))
"""


def scaling(workdir: Path, reps=(1, 2, 5), steps=(4000, 1000, 200), ranks=(1, 2), neigh=("nsq",)) -> list[dict]:
    """Time per particle-step and peak memory of the 1000-sphere packing replicated k×k×k.

    ``neigh``: the neighbour-list styles to time.  ``nsq`` is what runs use (it keeps the rolling
    springs right in serial, README: traps) and costs O(N²) per rebuild; ``bin`` is O(N) and shows
    what the contact law itself costs at large N.  Memory per particle is given both as peak RSS/N
    and as the marginal (RSS − RSS of the smallest N)/(N − smallest N), which leaves out the fixed
    cost of Python, LAMMPS and its libraries.
    """
    from lammps_triax.lammps.mpi import mpi_env, mpirun_executable
    workdir = Path(workdir).resolve()  # the timed processes run in it (absolute paths in their arguments)
    workdir.mkdir(parents=True, exist_ok=True)
    spec = prepare_packing(workdir)
    (workdir / "spec.json").write_text(json.dumps(spec.to_dict()))
    (workdir / "scale.py").write_text(_SCALE_SCRIPT)
    rows = []
    for style in neigh:
        base = None
        for k, nsteps in zip(reps, steps):
            for np_ in ranks:
                if k == 1 and np_ > 1:
                    continue
                out = workdir / f"scale_{style}_{k}_{np_}.json"
                cmd = [sys.executable, str(workdir / "scale.py"), str(workdir), str(workdir / "spec.json"), str(k),
                       str(nsteps), style, str(out)]
                if np_ > 1:
                    cmd = [mpirun_executable(), "-np", str(np_)] + cmd
                _check(cmd, cwd=workdir, env=mpi_env())  # the rendered setup writes history.csv to the cwd
                r = json.loads(out.read_text())
                r.update(ranks=np_, neigh=style, us_per_particle_step=1e6 * r["wall_s"] / (r["n"] * r["steps"]),
                         bytes_per_particle=1024 * r["peak_rss_kB"] / r["n"])
                if np_ == 1:
                    if base is None:
                        base = r
                    elif r["n"] > base["n"]:
                        r["marginal_bytes_per_particle"] = 1024 * (r["peak_rss_kB"] - base["peak_rss_kB"]) / (r["n"] - base["n"])
                    r["time_ratio_to_smallest"] = r["us_per_particle_step"] / base["us_per_particle_step"]
                rows.append(r)
    return rows


def sweep_specs(n_runs: int = 24, n: int = 150) -> list[RunSpec]:
    """The scaling sweep: ``n_runs`` seeds of a small drained test (about 15,000 steps each: a
    fast compression, gain and cap 8 /s, and 1 % of shear)."""
    return [RunSpec(name=f"s{seed}", sample=Sample(n=n, seed=seed, mu_prep=0.3),
                    stages=(Compress(gain=8.0, max_rate=8.0), Equilibrate(), Drained(rate=0.5, eps_a_end=0.01)),
                    output=Output(history_every=500)) for seed in range(1, n_runs + 1)]


def sweep_scaling(workdir: Path, workers=(1, 2), n_runs: int = 24) -> dict:
    """Wall time of the same sweep (:func:`sweep_specs`) in this process and on each number of
    local Dask workers, into fresh folders (nothing reused); speed-up and efficiency against one
    worker, and the executor's cost per run (wall × workers − the runs' own time, per run)."""
    from lammps_triax.workflows.executor import Executor
    from lammps_triax.workflows.sweep import run_specs
    specs = sweep_specs(n_runs)
    rows = []
    for k in (0, *workers):   # 0: in this process, one run after the other
        t0 = time.perf_counter()
        with Executor(max(k, 1), local=k > 0, say=lambda s: None, progress=False):
            res = run_specs(specs, workdir / f"workers{k}", jobs=max(k, 1), reuse=False)
        wall = time.perf_counter() - t0
        runs = sum(r.wall_s for r in res)
        rows.append({"workers": k or "in-process", "wall_s": wall, "complete": sum(r.ok for r in res),
                     "runs_wall_s": runs, "overhead_per_run_s": (wall * max(k, 1) - runs) / len(specs)})
        print(f"sweep scaling: {len(specs)} runs, {rows[-1]['workers']} worker(s): {wall:.1f} s wall "
              f"({rows[-1]['complete']} complete)")
    one = next(r for r in rows if r["workers"] == 1)["wall_s"]
    for r in rows:
        if r["workers"] != "in-process":
            r["speedup"] = one / r["wall_s"]
            r["efficiency"] = r["speedup"] / r["workers"]
    return {"runs": len(specs), "n": specs[0].sample.n, "rows": rows}


def time_to_solution(programs: list[Path], out: Path, jobs: int = 2, inertial_number: Optional[float] = None,
                     fast: bool = False, scheduler: Optional[str] = None) -> dict:
    """Wall time of the programs run as one command (``lammps-triax run PROGRAMS... --jobs``, all
    runs and density calibrations in one pool), optionally at a target inertial number; with the
    worker time each program's runs and the calibrations took (from run.json), to show where it goes."""
    extra = ["--inertial-number", str(inertial_number)] if inertial_number else []
    extra += ["--fast"] if fast else []
    extra += ["--scheduler", scheduler] if scheduler else []
    cmd = [sys.executable, "-m", "lammps_triax", "run", *map(str, programs), "--out", str(out), "--jobs", str(jobs),
           "--quiet", "--force", *extra]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    per = {}
    found = [(rj.parent.parent.name, rj) for rj in sorted(Path(out).glob("*/*/run.json"))]
    found += [("calibration compressions", rj) for rj in sorted(Path(out).glob("_preparation/runs/*/*/run.json"))]
    for group, rj in found:
        rec = RunRecord.read(rj)
        g = per.setdefault(group, {"runs": 0, "complete": 0, "run_wall_s": 0.0, "copied": 0, "first_stage_from_cache": 0})
        g["runs"] += 1
        g["complete"] += rec.get("status") == "complete"
        # a copied run (the same run in another program) took no worker time; a run that started
        # after the calibration's compression took only its own (the compression is counted there)
        g["copied"] += bool(rec.get("copied_from"))
        g["first_stage_from_cache"] += bool((rec.get("first_stage_from") or {}).get("used"))
        g["run_wall_s"] += 0.0 if rec.get("copied_from") else float(rec.get("wall_s") or 0.0)
    # the output folder is a temporary one: recorded as OUT, not as this machine's path
    shown = [("OUT" if c == str(out) else c) for c in cmd[3:]]
    tail = [line.replace(str(out), "OUT") for line in res.stdout.strip().splitlines()[-3:]] if res.stdout else []
    return {"programs": [str(p) for p in programs], "command": " ".join(["lammps-triax", *shown]), "wall_s": wall,
            "returncode": res.returncode, "jobs": jobs, "inertial_number": inertial_number, "fast": fast,
            "per_program_worker_s": per, "tail": tail,
            "stderr_tail": res.stderr.strip().splitlines()[-3:] if res.returncode else []}


def run_bench(out: Path, sections=("per_step", "scaling"), steps: int = 20000, repeats: int = 3,
              programs: Optional[list[Path]] = None, jobs: int = 2, neigh=("nsq", "bin"),
              inertial_number: Optional[float] = None, fast: bool = False, scheduler: Optional[str] = None) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    result = {"machine": machine(), "uptime_before": _uptime(),
              "note": "ratios measured side by side in one run; absolute times depend on the machine and its load"}
    with tempfile.TemporaryDirectory(dir=os.environ.get("LAMMPS_TRIAX_BENCH_TMP")) as tmp:
        work = Path(tmp) if not os.environ.get("LAMMPS_TRIAX_BENCH_KEEP") else Path(os.environ["LAMMPS_TRIAX_BENCH_KEEP"])
        if "per_step" in sections:
            result["per_step"] = per_step(work / "per_step", steps=steps, repeats=repeats)
            _print_per_step(result["per_step"])
        if "profile" in sections:
            result["profile"] = profile(work / "per_step", steps=steps)
            pr = result["profile"]
            print("profile: deck " + ", ".join(f"{k} {v:.1f} %" for k, v in pr["deck_breakdown_pct"].items()) +
                  f"; driver: Python callback {pr['driver_callback_pct']:.1f} % of the stage's wall time")
        if "scaling" in sections:
            result["scaling"] = scaling(work / "scaling", neigh=tuple(neigh))
            for r in result["scaling"]:
                extra = (f", ×{r['time_ratio_to_smallest']:.2f} of the smallest N" if "time_ratio_to_smallest" in r else "") + \
                        (f", marginal {r['marginal_bytes_per_particle']:.0f} B/particle" if "marginal_bytes_per_particle" in r else "")
                print(f"scaling ({r['neigh']}): N={r['n']:>7} ranks={r['ranks']} {r['us_per_particle_step']:.3f} "
                      f"us/particle-step, {r['bytes_per_particle']:.0f} B/particle peak RSS{extra}, first neighbour build "
                      f"{r.get('setup_s', float('nan')):.2f} s")
        if "tts" in sections and programs:
            result["time_to_solution"] = time_to_solution(programs, work / "tts", jobs=jobs,
                                                          inertial_number=inertial_number, fast=fast,
                                                          scheduler=scheduler)
            r = result["time_to_solution"]
            for g, v in r["per_program_worker_s"].items():
                print(f"time to solution: {g}: {v['complete']} of {v['runs']} runs complete, {v['run_wall_s'] / 60:.1f} "
                      f"worker-min ({v.get('copied', 0)} copied, {v.get('first_stage_from_cache', 0)} started after "
                      "a cached compression)")
            from lammps_triax.workflows.batch import program_paths
            print(f"time to solution: {len(program_paths(programs))} programs in one command, {r['wall_s'] / 60:.1f} min wall with "
                  f"--jobs {r['jobs']} (exit {r['returncode']})")
        if "sweep_scaling" in sections:
            result["sweep_scaling"] = sweep_scaling(work / "sweep_scaling", workers=tuple(range(1, jobs + 1)))
            for r in result["sweep_scaling"]["rows"]:
                if "efficiency" in r:
                    print(f"sweep scaling: {r['workers']} worker(s): speed-up {r['speedup']:.2f}, "
                          f"efficiency {100 * r['efficiency']:.0f} %")
    result["uptime_after"] = _uptime()
    # sections not run this time keep their earlier figures (each with the uptime it was taken at)
    old = read_json(out / "bench.json") if (out / "bench.json").exists() else {}
    taken = {**old.get("taken", {}), **{sec: {"uptime_before": result["uptime_before"], "uptime_after": result["uptime_after"]}
                                        for sec in ("per_step", "profile", "scaling", "time_to_solution",
                                                    "sweep_scaling") if sec in result}}
    result = {**old, **result, "taken": taken}
    atomic_write_json(out / "bench.json", result)
    print(f"wrote {out / 'bench.json'}")
    return result


def _print_per_step(r: dict) -> None:
    for k in ("driver", "deck", "yade"):
        if f"{k}_particle_steps_per_s_median" in r:
            print(f"per-step: {k:6s} {r[f'{k}_particle_steps_per_s_median'] / 1e6:6.2f} M particle-steps/s (median), "
                  f"{r[f'{k}_particle_steps_per_s_max'] / 1e6:6.2f} (best) over {r['repeats']} repeats")
    if "lammps_over_yade" in r:
        print(f"per-step: lammps_triax deck / YADE = {r['lammps_over_yade']:.2f}, driver / YADE = {r['driver_over_yade']:.2f}")
    print(f"per-step: driver overhead vs deck = {100 * r['driver_overhead']:+.1f} %")
