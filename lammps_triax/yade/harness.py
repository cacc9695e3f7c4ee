"""YADE cross-check harness: the same packing and contact law in LAMMPS and YADE, curve by curve.

The chain (``lammps-triax yade-check PROGRAM --out DIR``, :mod:`lammps_triax.yade.check`), for every run
of the program:

1. LAMMPS prepares the sample as the run says (its stages before the first shear stage:
   compress, equilibrate), in ``DIR/<run>/prep``;
2. the state after the preparation (its restart) is exported exactly (:func:`export_state`):
   positions, radii, velocities and spins, the cell, and for every contact its tangential force
   and rolling moment (normal forces follow from the positions);
3. every shear stage of the run (drained, undrained) starts from that same state in LAMMPS
   (``DIR/<run>/lammps_<i>_<kind>``, the run's own numerics; ``--remap`` adds other
   kinematics) and in YADE (``DIR/<run>/yade_<i>_<kind>``: ``yade_triax.py`` in a subprocess,
   mapped material, same time step, local damping, strain rate and stress level);
4. :mod:`lammps_triax.yade.compare` reads both histories (the same CSV schema) and writes
   the comparison table (CSV + markdown) and overlay figures (PNG) in ``DIR``.

Sign conventions of the export (measured on two spheres, tests/test_yade_crosscheck.py):
``compute pair/local`` of ``pair granular`` gives in p1–p3 the tangential force on the
contact's first atom (patom1), in p5–p7 the rolling pseudo-force F_r on it and in p10–p12
the branch x1 − x2; the rolling moment on atom 1 is M_r = R_eff n × F_r, n = (x1 − x2)/|x1 − x2|.

Rigid walls (sample.boundary = "walls"): the spheres, the walls' box and the sphere–sphere
contacts go to YADE's ``aabbWalls`` + ``TriaxialStressController``; the sphere–wall contacts are
frictionless in the study (no tangential state to carry over).
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from lammps_triax.lammps.mpi import lammps_module
from lammps_triax.io import atomic_write_json, atomic_write_text
from lammps_triax.model.specs import Output, RunSpec, preparation_stages
from lammps_triax.model.record import RunRecord, read_record
from lammps_triax.yade import mapping

SCRIPT = Path(__file__).with_name("yade_triax.py")
SHEAR_KINDS = ("drained", "undrained")
YADE_TIMEOUT_S = 6 * 3600


def yade_executable() -> Optional[str]:
    """The ``yade`` command (Debian package), or None."""
    return shutil.which("yade")


# ----------------------------------------------------------------------------- the exported state

@dataclass
class PackingState:
    """A DEM state in LAMMPS atom order (sorted by atom ID): a periodic cell with its origin at 0,
    or spheres between rigid walls (``walls`` = the inner faces, lo and hi)."""

    cell: np.ndarray          # (3,) cell lengths (periodic) or wall distances (walls), m
    x: np.ndarray             # (N, 3) positions: in [0, L) (periodic), as in LAMMPS (walls)
    radius: np.ndarray        # (N,)
    v: np.ndarray             # (N, 3) velocities (the cell is at rest: no affine part)
    omega: np.ndarray         # (N, 3)
    pairs: np.ndarray         # (C, 2) 0-based sphere indices of the touching pairs
    ft: np.ndarray            # (C, 3) tangential force on the pair's first sphere, N
    mr: np.ndarray            # (C, 3) rolling moment on the pair's first sphere, N m
    stress: np.ndarray        # (3,) sxx, syy, szz (Pa, compression positive), LAMMPS contact virial
    step: int = 0
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    walls: Optional[tuple] = None   # ((xlo, ylo, zlo), (xhi, yhi, zhi)) of the wall faces; None: periodic

    @property
    def n(self) -> int:
        return len(self.radius)

    @property
    def coordination(self) -> float:
        """Z = 2 C / N."""
        return 2.0 * len(self.pairs) / self.n

    def write(self, folder: Path) -> tuple[Path, Path]:
        """spheres.csv (x, y, z, radius, vx.., wx..) and contacts.csv (i, j, ft, mr) at full precision."""
        folder.mkdir(parents=True, exist_ok=True)
        sp, co = folder / "spheres.csv", folder / "contacts.csv"
        rows = ["x,y,z,radius,vx,vy,vz,wx,wy,wz"]
        for k in range(self.n):
            vals = [*self.x[k], self.radius[k], *self.v[k], *self.omega[k]]
            rows.append(",".join(repr(float(v)) for v in vals))
        atomic_write_text(sp, "\n".join(rows) + "\n")
        rows = ["i,j,ftx,fty,ftz,mrx,mry,mrz"]
        for (i, j), f, m in zip(self.pairs.tolist(), self.ft, self.mr):
            rows.append(f"{i},{j}," + ",".join(repr(float(v)) for v in (*f, *m)))
        atomic_write_text(co, "\n".join(rows) + "\n")
        return sp, co


def export_state(lmp) -> PackingState:
    """Read the current state out of a LAMMPS instance (it runs ``run 0 post no`` for that).

    Uses ``compute pair/local`` with force columns, which calls ``pair->single()``; the
    trajectory of this instance may then differ in the last bits, so export from an instance
    that does not go on (the harness reads the restart into a fresh instance for this)."""
    lm = lammps_module()
    lmp.commands_string("compute xpl all pair/local p1 p2 p3 p5 p6 p7 p10 p11 p12 cutoff radius\n"
                        "compute xpp all property/local patom1 patom2 cutoff radius\n"
                        "run 0 post no\n")
    nloc = lmp.extract_setting("nlocal")
    tags = np.array(lmp.numpy.extract_atom("id")[:nloc], dtype=int)
    order = np.argsort(tags)
    tags = tags[order]
    x = np.array(lmp.numpy.extract_atom("x")[:nloc], float)[order]
    v = np.array(lmp.numpy.extract_atom("v")[:nloc], float)[order]
    w = np.array(lmp.numpy.extract_atom("omega")[:nloc], float)[order]
    r = np.array(lmp.numpy.extract_atom("radius")[:nloc], float)[order]
    box = lmp.extract_box()
    lo, hi = np.array(box[0], float), np.array(box[1], float)
    periodic = all(box[5])
    rows = lmp.extract_compute("xpl", lm.LMP_STYLE_LOCAL, lm.LMP_SIZE_ROWS)
    if rows:
        pl = np.array(lmp.numpy.extract_compute("xpl", lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_ARRAY), float).reshape(-1, 9)
        pp = np.array(lmp.numpy.extract_compute("xpp", lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_ARRAY), float).reshape(-1, 2)
    else:
        pl, pp = np.zeros((0, 9)), np.zeros((0, 2))
    index = {int(t): k for k, t in enumerate(tags)}
    pairs = np.array([[index[int(a)], index[int(b)]] for a, b in pp], dtype=int).reshape(-1, 2)
    ft = pl[:, 0:3]
    branch = pl[:, 6:9]
    nrm = branch / np.linalg.norm(branch, axis=1)[:, None]
    r1, r2 = r[pairs[:, 0]], r[pairs[:, 1]]
    reff = r1 * r2 / (r1 + r2)
    mr = reff[:, None] * np.cross(nrm, pl[:, 3:6])
    walls = None
    if periodic:
        L = hi - lo
        xs = np.mod(x - lo, L)  # the cell's origin at 0, every position inside [0, L)
    else:  # the walls' faces (templates/boundary_walls.j2: variables w<axis>lo, w<axis>hi)
        wlo = tuple(float(lmp.extract_variable(f"w{a}lo")) for a in "xyz")
        whi = tuple(float(lmp.extract_variable(f"w{a}hi")) for a in "xyz")
        walls, L, xs = (wlo, whi), np.array(whi) - np.array(wlo), x
    stress = np.array([lmp.extract_variable(k) for k in ("sxx", "syy", "szz")], float)
    lmp.commands_string("uncompute xpl\nuncompute xpp\n")
    return PackingState(cell=L, x=xs, radius=r, v=v, omega=w, pairs=pairs, ft=ft, mr=mr, stress=stress,
                        step=int(lmp.get_thermo("step")), ids=tags, walls=walls)


# ----------------------------------------------------------------------------- the runs

def shear_stages(spec: RunSpec) -> list[tuple[int, object]]:
    """(1-based index, stage) of each drained/undrained stage; each starts from the preparation."""
    n = len(preparation_stages(spec.stages))
    return [(i, st) for i, st in enumerate(spec.stages, start=1) if st.kind in SHEAR_KINDS and i > n]


def output_every(spec: RunSpec, stage, dt: float, rows_to_01: int = 20) -> int:
    """Steps between history rows: at least ``rows_to_01`` rows up to 0.1 % axial strain (the
    secant stiffness), and no more often than every 50 steps."""
    steps_01 = 0.001 / (stage.rate * dt)
    return int(max(50, min(spec.output.history_every, steps_01 // rows_to_01)))


def shear_spec(spec: RunSpec, stage, remap: Optional[str] = None, every: Optional[int] = None) -> RunSpec:
    """The preparation stages plus one shear stage (the plan's stage numbering for the shear run)."""
    num = spec.numerics if remap is None else dataclasses.replace(spec.numerics, remap=remap)
    out = spec.output if every is None else dataclasses.replace(spec.output, history_every=every,
                                                                  restart_each_stage=False, dump_every=None)
    return spec.replace(stages=preparation_stages(spec.stages) + (stage,), numerics=num, output=out)


def prepare(spec: RunSpec, folder: Path, progress: bool = False, cache_dir: Optional[Path] = None) -> Path:
    """LAMMPS preparation of the run (resumable); returns the restart after its last stage.  A first
    stage the preparation cache ``cache_dir`` holds (a density calibration's compression) is not
    computed again (``runner.run_spec(first_stage_from)``: the same stage, byte for byte)."""
    from lammps_triax.runs.runner import run_spec
    from lammps_triax.workflows.preparation import first_stage_folder
    prep = spec.replace(stages=preparation_stages(spec.stages),
                        output=dataclasses.replace(spec.output, restart_each_stage=True))
    first = first_stage_folder(prep, cache_dir) if cache_dir is not None and Path(cache_dir).is_dir() else None
    rec = run_spec(prep, folder, resume=True, progress=progress, first_stage_from=first)
    last = rec["stages"][-1]
    return folder / last["restart"]


def _session(spec: RunSpec, folder: Path, restart: Path, n_prep: int, note: str):
    from lammps_triax.lammps.driver import LammpsSession
    from lammps_triax.lammps.plan import build_plan
    from lammps_triax.runs.runner import continue_from_restart
    plan = build_plan(spec)
    folder.mkdir(parents=True, exist_ok=True)
    session = LammpsSession(plan, folder)
    session._input.write_text("")
    continue_from_restart(session, str(Path(restart).resolve()), n_prep, note=note)
    return plan, session


def export_from_restart(spec: RunSpec, restart: Path, folder: Path) -> PackingState:
    """The state stored in ``restart`` (after the preparation), as :func:`export_state` reads it."""
    n_prep = len(preparation_stages(spec.stages))
    plan, session = _session(spec.replace(stages=preparation_stages(spec.stages)), folder, restart, n_prep, "export")
    try:
        return export_state(session.lmp)
    finally:
        session.close()


def run_lammps_shear(spec: RunSpec, stage, restart: Path, folder: Path, remap: Optional[str] = None,
                     every: Optional[int] = None) -> Path:
    """One shear stage in LAMMPS from the prepared state; returns its history.csv (a complete one
    for the same spec and restart is reused)."""
    from lammps_triax.lammps.plan import HISTORY_COLUMNS
    n_prep = len(preparation_stages(spec.stages))
    sspec = shear_spec(spec, stage, remap, every)
    key = {"spec": sspec.to_dict(), "restart": str(Path(restart).resolve())}
    rec = read_record(folder) if (folder / "history.csv").exists() else None
    if rec is not None and rec.get("key") == key:
        return folder / "history.csv"
    plan, session = _session(sspec, folder, restart, n_prep, "yade-check shear")
    try:
        atomic_write_text(folder / "history.csv", ",".join(HISTORY_COLUMNS) + "\n")
        t0 = time.perf_counter()
        res = session.run_stage(plan.stages[-1])
        RunRecord(key=key, code="lammps", remap=sspec.numerics.remap, dt=plan.dt, steps=res.steps,
                  wall_s=time.perf_counter() - t0, end_state=res.state,
                  history_every=sspec.output.history_every).write(folder)
    finally:
        session.close()
    return folder / "history.csv"


def material_dict(spec: RunSpec) -> dict:
    m = spec.contact_material()
    return {"Ec": m.Ec, "nu_c": m.nu_c, "mu": m.friction, "beta": m.beta, "eta": m.eta, "rho": m.density}


def boundary_job(state: PackingState, spec: RunSpec) -> dict:
    """The job's ``cell`` (periodic) or ``walls`` entry for a state."""
    if state.walls is None:
        return {"cell": [float(v) for v in state.cell]}
    w = spec.sample.walls
    return {"walls": {"lo": list(state.walls[0]), "hi": list(state.walls[1]), "mu": w.friction,
                      "young": w.Ec if w.Ec is not None else spec.contact_material().Ec}}


def yade_job(state: PackingState, spec: RunSpec, stage, every: int, name: str = "yade") -> dict:
    """The YADE job for one shear stage from an exported state (files spheres.csv, contacts.csv)."""
    from lammps_triax.lammps.plan import build_plan
    from lammps_triax.lammps.render import _g
    plan = build_plan(spec)
    job = {"name": name, "spheres_csv": "spheres.csv", "contacts_csv": "contacts.csv",
           "material": material_dict(spec), "damping": spec.material.damping,
           # LAMMPS runs the time step the template writes (12 digits); YADE gets the same number
           "dt": float(_g(plan.dt)), "d50": plan.d50, "out_csv": "history.csv", **boundary_job(state, spec)}
    st = {"kind": stage.kind, "name": stage.kind, "rate": stage.rate, "eps_a_end": stage.eps_a_end,
          "output_every": every, "max_steps": 10 ** 9}
    if stage.kind == "drained":
        st["p0_Pa"] = stage.cell_pressure or spec.sample.p0
    job["stage"] = st
    return job


def run_yade(state: PackingState, job: dict, folder: Path, timeout: float = YADE_TIMEOUT_S) -> Path:
    """Write the state and the job into ``folder`` and run YADE on it; returns its history.csv."""
    exe = yade_executable()
    if exe is None:
        raise FileNotFoundError("yade is not installed (apt-get install -y yade)")
    done = folder / "history.summary.json"
    if done.exists() and (folder / "job.json").exists() and json.loads((folder / "job.json").read_text()) == job:
        return folder / "history.csv"  # the same job ran to its end before
    done.unlink(missing_ok=True)
    folder.mkdir(parents=True, exist_ok=True)
    state.write(folder)
    atomic_write_json(folder / "job.json", job)
    t0 = time.perf_counter()
    proc = subprocess.run([exe, "-n", "-j1", "-x", str(SCRIPT), "job.json"], cwd=folder, capture_output=True,
                          text=True, timeout=timeout)
    atomic_write_text(folder / "yade.log", proc.stdout + proc.stderr)
    if proc.returncode != 0 or not (folder / "history.csv").exists():
        raise RuntimeError(f"YADE failed in {folder} (exit {proc.returncode}): {(proc.stdout + proc.stderr)[-2000:]}")
    summary = json.loads((folder / "history.summary.json").read_text())
    summary["wall_s"] = time.perf_counter() - t0
    atomic_write_json(folder / "history.summary.json", summary)
    return folder / "history.csv"


@dataclass
class CheckResult:
    """The histories of one shear stage of one run: YADE and each LAMMPS kinematics."""

    run: str
    stage: str
    boundary: str
    yade: Optional[Path]
    lammps: dict            # remap (periodic) or "walls" -> history.csv
    initial: dict           # the exported state: p, q, Z (kPa, -)


def check_run(spec: RunSpec, out: Path, remaps: tuple = (), yade: bool = True, progress: bool = False,
              timeout: float = YADE_TIMEOUT_S, cache_dir: Optional[Path] = None) -> list[CheckResult]:
    """Prepare one run in LAMMPS, then shear the same state in YADE and LAMMPS (the run's own
    kinematics and each of ``remaps``); histories under ``out``."""
    out = Path(out)
    restart = prepare(spec, out / "prep", progress=progress, cache_dir=cache_dir)
    state = export_from_restart(spec, restart, out / "export")
    sxx, syy, szz = state.stress
    initial = {"p_kPa": (sxx + syy + szz) / 3e3, "q_kPa": (szz - 0.5 * (sxx + syy)) / 1e3, "Z": state.coordination}
    atomic_write_json(out / "export" / "state.json", {**initial, "contacts": len(state.pairs), "n": state.n,
                                                      "cell_m": [float(v) for v in state.cell]})
    from lammps_triax.lammps.plan import build_plan
    plan = build_plan(spec)
    results = []
    for i, stage in shear_stages(spec):
        every = output_every(spec, stage, plan.dt)
        tag = f"{i}_{stage.kind}"
        hist = {}
        if state.walls is not None:  # rigid walls: no cell kinematics to choose
            hist["walls"] = run_lammps_shear(spec, stage, restart, out / f"lammps_{tag}", None, every)
        for remap in dict.fromkeys((spec.numerics.remap,) + tuple(remaps)) if state.walls is None else ():
            hist[remap] = run_lammps_shear(spec, stage, restart, out / f"lammps_{tag}_{remap}", remap, every)
        yh = None
        if yade:
            yh = run_yade(state, yade_job(state, spec, stage, every, name=f"{spec.name}:{tag}"),
                          out / f"yade_{tag}", timeout=timeout)
        results.append(CheckResult(spec.name, tag, spec.sample.boundary, yh, hist, initial))
    return results


# ----------------------------------------------------------------------------- the comparison

def compare_results(results: list[CheckResult], out: Path) -> tuple[Path, Path, list[Path]]:
    """Table (CSV + markdown) and one overlay figure per run and shear stage."""
    from lammps_triax.yade import compare
    rows, figs = [], []
    for r in results:
        hs = {code: compare.read(p, r.initial) for code, p in r.lammps.items()}
        if r.yade is not None:
            hs = {"yade": compare.read(r.yade), **hs}
        for code, h in hs.items():
            rows.append({"run": r.run, "stage": r.stage, "code": code, **compare.figures(h)})
        figs.append(compare.overlay(hs, out / f"overlay_{r.run}_{r.stage}.png", f"{r.run}: {r.stage} ({r.boundary})"))
    tab = compare.table(rows)
    csv_path, md_path = out / "comparison.csv", out / "comparison.md"
    tab.to_csv(csv_path, index=False)
    atomic_write_text(md_path, compare.markdown(tab))
    return csv_path, md_path, figs
