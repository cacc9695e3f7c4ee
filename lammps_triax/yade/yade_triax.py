"""Run one DEM job in YADE: ``yade -n -x yade_triax.py job.json`` (add ``-j1`` for one thread).

This file runs inside YADE with the *system* Python (``/usr/bin/python3``), which does not have
``lammps_triax`` or its dependencies: it uses only the standard library and YADE, and loads
``mapping.py`` from its own directory by path.  Its pure helpers (:func:`d50_by_mass`,
:func:`inertial_number`, :func:`validate_job`, the column lists) import without YADE.

Job JSON (SI units; relative paths are relative to the job file's directory)
--------------------------------------------------------------------------
::

    {
      "cell": [Lx, Ly, Lz],                 # periodic orthogonal cell, origin at 0 ...
      "walls": {"lo": [x,y,z], "hi": [x,y,z],  # ... or a rigid box (inner faces), not both
                "thickness": t,             #   optional, default 0.1 * min(hi - lo)
                "mu": 0.0,                  #   optional wall friction coefficient
                "young": Ec},               #   optional wall modulus: kn_wall = 2 Ec Ew r/(Ec + Ew)
      "spheres": [[x, y, z, r], ...],       # or "spheres_csv": path with columns x,y,z,radius
                                            #   (and optionally vx,vy,vz,wx,wy,wz: start velocities)
      "contacts_csv": path,                 # optional: start state of the contacts, columns
                                            #   i,j (0-based sphere indices), ftx,fty,ftz (tangential
                                            #   force on sphere i), mrx,mry,mrz (rolling moment on i);
                                            #   see YadeTriaxJob._import_state
      "load_state": path,                   # optional: start from a state saved by "save_state"
                                            #   (then cell/walls/spheres/material come from it)
      "material": {"Ec": .., "nu_c": .., "mu": .., "beta": .., "eta": .., "rho": ..},
      "damping": 0.2,                       # NewtonIntegrator local (Cundall) damping
      "dt": 1e-6,                           # used exactly: no time stepper
      "roll_cap": "mean_radius",            # optional: "mean_radius" (default) writes
                                            #   maxRollPl = eta (r1 + r2)/2 into every contact;
                                            #   "yade_min" keeps YADE's eta min(r1, r2)
      "roll_cap_every": 20,                 # optional: steps between those rewrites (>= 1);
                                            #   a Python loop over contacts, ~13 % of the run
                                            #   time at 20 with 1000 spheres
      "avoid_granular_ratcheting": true,    # optional: Ig2_Sphere_Sphere_ScGeom6D flag (YADE default)
      "d50": m,                             # optional: diameter for I (default: d50 by mass)
      "stage": {...} or [{...}, {...}],     # one stage, or several run in sequence
      "out_csv": path,                      # history (or two-sphere) CSV
      "save_state": path,                   # optional: O.save() after the last stage (.yade.gz)
      "packing_csv": path                   # optional: the spheres after the last stage in the CSV
                                            #   packing layout of lammps_triax.model.packing (box line, then
                                            #   x,y,z,radius; periodic centres wrapped into the cell)
    }

Stage keys::

    {"kind": "isotropic" | "drained" | "undrained" | "two_sphere" | "kinematic",
     "name": "shear",             # optional label written to the "stage" column (default: kind)
     "p0_Pa": 1e5,                # confining stress (isotropic, drained)
     "rate": 0.08,                # axial (z) compression strain rate, 1/s (drained, undrained)
     "rate_kind": "engineering",  # "engineering": dH/dt = -rate H0 (default); "true": d ln H/dt = -rate
     "eps_a_end": 0.05,           # stop at this engineering axial strain (drained, undrained)
     "output_every": 1000,        # steps between CSV rows
     "max_steps": 10**7,          # hard stop for the stage
     "max_strain_rate": 1.0,      # cap on the servo's strain rate for stress-controlled axes
                                  #   (default: 1.0 isotropic, 2*rate drained; with walls it
                                  #   sets TSC max_vel = max_strain_rate * mean(L)/2/3.75)
     "tol": 0.01,                 # isotropic: stop when every |s_ii - p0| <= tol p0 ...
     "unbalanced": 0.01,          #   ... and utils.unbalancedForce() <= this
     "motion": {...},             # two_sphere only, see below
     "vel_grad": [[..], [..], [..]], "steps": n}   # kinematic only

Stage kinds:

* ``isotropic``: all three normal stresses servo-controlled to p0 (PeriTriaxController, stressMask 7,
  globUpdate 1; with walls TriaxialStressController).  Ends on ``tol`` and ``unbalanced``, or max_steps.
* ``drained``: x, y stress-controlled at p0, z compressed at ``rate`` (PeriTriaxController with
  stressMask 3, z strain-controlled at maxStrainRate[2] = current true rate; with walls
  TriaxialStressController stressMask 3, goal3 = -true rate, strainDamping 0).
* ``undrained``: constant volume: velGrad = diag(r/2, r/2, -r), r the current true rate
  (periodic: ``O.cell.velGrad``; walls: all six walls strain-rate controlled).
  The true rate is refreshed every ``output_every`` steps (engineering rate: r = rate H0/H).
* ``two_sphere``: exactly two spheres, no cell or walls; both spheres' motion is prescribed
  (all DOFs blocked) for ``motion.steps`` steps.  ``motion`` keys (each a 3-vector, default 0):
  ``vel1``, ``vel2``, ``ang_vel1``, ``ang_vel2`` (``rotate_ang_vel`` is an alias of
  ``ang_vel2``), and ``steps``.
* ``kinematic``: periodic cell only; ``O.cell.velGrad = vel_grad`` (constant; with ``"linear": true``
  rescaled every step so that dL/dt = vel_grad L0 stays constant) for ``steps`` steps,
  the spheres free (a huge density makes their motion the affine one).  Writes the contacts
  at the end (columns CONTACT_COLUMNS: i < j, normal and tangential force and rolling moment
  on sphere i) instead of a history.

History CSV (one row every output_every steps, also at the start and the end of a stage)::

    step,time_s,stage,eps_a,eps_v,e,p_kPa,q_kPa,sxx_kPa,syy_kPa,szz_kPa,Z,I

step and time_s are YADE's O.iter and O.time (cumulative, also across a load_state); compression
positive; eps_a = (H0 - H)/H0 and eps_v = (V0 - V)/V0 from the start of the stage (H the z size);
p = (sxx + syy + szz)/3; q = szz - (sxx + syy)/2; e = V/Vs - 1 (Vs total sphere volume);
Z = 2 (sphere-sphere contacts with nonzero normal force)/N_spheres; I = rate d50 sqrt(rho/p)
(NaN when the stage has no rate).  Periodic stresses are ``-utils.getStress()`` (Love-Weber over
all contacts, cell volume); with walls they are the wall forces over the current face areas, and
V, H are from the walls' inner faces.

Two-sphere CSV (one row per step)::

    step,fn,fs,mroll_x,mroll_y,mroll_z,mroll_norm,time_s,overlap,shear_disp,theta_roll,kn,ks,kr,
    max_roll_pl,ktw,mtwist_norm

fn, fs = |normalForce|, |shearForce|; mroll_* = CohFrictPhys.moment_bending (mtwist_norm =
|moment_twist|, 0 with the mapping); max_roll_pl = the maxRollPl the law used in that step; overlap =
penetrationDepth; shear_disp = |tangential part of (vel2 - vel1)| * k dt and theta_roll = |bending
part of (ang_vel2 - ang_vel1)| * k dt after k steps (YADE's incremental laws add velocity * dt at
every step, the force of step k included, so these are the increments the law has summed).

A summary (stop reason, steps, wall time per stage) is written next to out_csv as
``<out_csv stem>.summary.json``.
"""
import csv
import json
import math
import os
import sys
import time

HISTORY_COLUMNS = ["step", "time_s", "stage", "eps_a", "eps_v", "e", "p_kPa", "q_kPa",
                   "sxx_kPa", "syy_kPa", "szz_kPa", "Z", "I"]
TWO_SPHERE_COLUMNS = ["step", "fn", "fs", "mroll_x", "mroll_y", "mroll_z", "mroll_norm",
                      "time_s", "overlap", "shear_disp", "theta_roll", "kn", "ks", "kr",
                      "max_roll_pl", "ktw", "mtwist_norm"]
STAGE_KINDS = ("isotropic", "drained", "undrained", "two_sphere", "kinematic")
CONTACT_COLUMNS = ["i", "j", "fnx", "fny", "fnz", "ftx", "fty", "ftz", "mrx", "mry", "mrz"]
MOTION_COLUMNS = ("vx", "vy", "vz", "wx", "wy", "wz")  # optional spheres_csv columns
MATERIAL_KEYS = ("Ec", "nu_c", "mu", "beta", "eta", "rho")
META_TAG = "lammps_triax_meta"  # O.tags key holding what a reloaded state needs


# ----------------------------------------------------------------------------- pure helpers

def d50_by_mass(radii):
    """Median diameter by mass, interpolated in log d between mass centres of the diameters.

    Same rule as ``lammps_triax.model.psd.SizeClasses.d50_by_mass`` (equal diameters form one class),
    so a sample built from size classes gives the same d50 on both sides.
    """
    mass = {}
    for r in radii:
        d = 2.0 * float(r)
        mass[d] = mass.get(d, 0.0) + d ** 3
    ds = sorted(mass)
    if len(ds) == 1:
        return ds[0]
    m = [mass[d] for d in ds]
    total = sum(m)
    cdf, acc = [], 0.0
    for mk in m:
        cdf.append((acc + 0.5 * mk) / total)
        acc += mk
    if 0.5 <= cdf[0]:
        return ds[0]
    if 0.5 >= cdf[-1]:
        return ds[-1]
    for k in range(1, len(ds)):
        if cdf[k] >= 0.5:
            w = (0.5 - cdf[k - 1]) / (cdf[k] - cdf[k - 1])
            return math.exp((1 - w) * math.log(ds[k - 1]) + w * math.log(ds[k]))
    return ds[-1]


def inertial_number(rate, d50, rho, p_Pa):
    """I = rate d50 sqrt(rho/p); NaN without a rate or for p <= 0."""
    if rate is None or not (p_Pa > 0):
        return float("nan")
    return rate * d50 * math.sqrt(rho / p_Pa)


def stages_of(job):
    """The job's stages as a list (``stage`` may be one dict or a list of dicts)."""
    st = job.get("stage")
    if st is None:
        raise ValueError("job has no 'stage'")
    return list(st) if isinstance(st, list) else [st]


def validate_job(job):
    """Raise ValueError on an inconsistent job; return the list of stages."""
    stages = stages_of(job)
    for k in ("dt", "out_csv"):
        if k not in job:
            raise ValueError(f"job needs '{k}'")
    if not job["dt"] > 0:
        raise ValueError("dt must be positive")
    for st in stages:
        kind = st.get("kind")
        if kind not in STAGE_KINDS:
            raise ValueError(f"stage kind {kind!r} not in {STAGE_KINDS}")
        if kind in ("isotropic", "drained") and not st.get("p0_Pa", 0) > 0:
            raise ValueError(f"{kind} stage needs p0_Pa > 0")
        if kind in ("drained", "undrained"):
            if not st.get("rate", 0) > 0 or not st.get("eps_a_end", 0) > 0:
                raise ValueError(f"{kind} stage needs rate > 0 and eps_a_end > 0")
            if st.get("rate_kind", "engineering") not in ("engineering", "true"):
                raise ValueError("rate_kind must be 'engineering' or 'true'")
        if kind == "kinematic" and ("cell" not in job or len(stages) != 1):
            raise ValueError("a kinematic stage needs a periodic 'cell' and must be the only stage")
        if kind == "two_sphere" and len(stages) != 1:
            raise ValueError("a two_sphere stage must be the only stage")
    if "load_state" not in job:
        if ("cell" in job) == ("walls" in job) and stages[0]["kind"] != "two_sphere":
            raise ValueError("give exactly one of 'cell' and 'walls'")
        if "spheres" not in job and "spheres_csv" not in job:
            raise ValueError("job needs 'spheres' or 'spheres_csv'")
        missing = [k for k in MATERIAL_KEYS if k not in job.get("material", {})]
        if missing:
            raise ValueError(f"material lacks {missing}")
    if job.get("roll_cap", "mean_radius") not in ("mean_radius", "yade_min"):
        raise ValueError("roll_cap must be 'mean_radius' or 'yade_min'")
    if int(job.get("roll_cap_every", 20)) < 1:
        raise ValueError("roll_cap_every must be >= 1")
    return stages


def read_spheres(job, base_dir):
    """[(x, y, z, r), ...] from ``spheres`` or ``spheres_csv`` (header with x,y,z,radius)."""
    if "spheres" in job:
        return [tuple(float(v) for v in s[:4]) for s in job["spheres"]]
    path = resolve(job["spheres_csv"], base_dir)
    with open(path, newline="") as f:
        rows = csv.DictReader(f)
        return [(float(r["x"]), float(r["y"]), float(r["z"]), float(r["radius"])) for r in rows]


def read_sphere_motion(job, base_dir):
    """[(vx, vy, vz, wx, wy, wz), ...] from ``spheres_csv`` when it has those columns, else None."""
    if "spheres_csv" not in job:
        return None
    with open(resolve(job["spheres_csv"], base_dir), newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or not all(k in rows[0] for k in MOTION_COLUMNS):
        return None
    return [tuple(float(r[k]) for k in MOTION_COLUMNS) for r in rows]


def read_contacts(job, base_dir):
    """{(i, j): (ft, mr)} from ``contacts_csv`` (0-based sphere indices i < j in file order,
    ft = tangential force on sphere i, mr = rolling moment on sphere i, 3-vectors)."""
    if "contacts_csv" not in job:
        return {}
    out = {}
    with open(resolve(job["contacts_csv"], base_dir), newline="") as f:
        for r in csv.DictReader(f):
            i, j = int(r["i"]), int(r["j"])
            ft = tuple(float(r[k]) for k in ("ftx", "fty", "ftz"))
            mr = tuple(float(r[k]) for k in ("mrx", "mry", "mrz"))
            if i > j:  # store with i < j: the other sphere feels the opposite force and moment
                i, j, ft, mr = j, i, tuple(-v for v in ft), tuple(-v for v in mr)
            out[(i, j)] = (ft, mr)
    return out


def resolve(path, base_dir):
    return path if os.path.isabs(path) else os.path.join(base_dir, path)


def _load_mapping():
    """Import mapping.py from this file's directory without importing the lammps_triax package."""
    import importlib.util
    here = os.path.dirname(os.path.abspath(sys.argv[0] if _in_yade() else __file__))
    spec = importlib.util.spec_from_file_location("_lammps_triax_yade_mapping",
                                                  os.path.join(here, "mapping.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _in_yade():
    return "yade" in sys.modules


# ----------------------------------------------------------------------------- YADE part

class YadeTriaxJob:
    """Builds the scene of one job and runs its stages (needs to run inside YADE)."""

    def __init__(self, job, base_dir):
        import yade  # noqa: F401  (fails clearly outside YADE)
        self.job = job
        self.base = base_dir
        self.stages = validate_job(job)
        self.mapping = _load_mapping()
        self.out_csv = resolve(job["out_csv"], base_dir)
        self.summary = {"job": job.get("name"), "stages": []}
        self.mode = None  # "periodic" | "walls" | "two_sphere"

    # -- scene -------------------------------------------------------------------------
    def build(self):
        from yade import O, utils
        from yade.wrapper import CohFrictMat
        job = self.job
        O.reset()
        if "load_state" in job:
            O.load(resolve(job["load_state"], self.base))
            meta = json.loads(O.tags[META_TAG])
            self.mode, self.eta, self.walls = meta["mode"], meta["eta"], meta.get("walls")
            self.rho = meta["rho"]
        else:
            m = job["material"]
            self.eta, self.rho = float(m["eta"]), float(m["rho"])
            grain = CohFrictMat(label="grain", **self.mapping.yade_material_params(
                m["Ec"], m["nu_c"], m["mu"], m["beta"], m["eta"], m["rho"]))
            O.materials.append(grain)
            self.walls = None
            if self.stages[0]["kind"] == "two_sphere":
                self.mode = "two_sphere"
            elif "cell" in job:
                self.mode = "periodic"
                O.periodic = True
                O.cell.setBox(*[float(v) for v in job["cell"]])
            else:
                self.mode = "walls"
                w = job["walls"]
                lo, hi = [float(v) for v in w["lo"]], [float(v) for v in w["hi"]]
                t = float(w.get("thickness", 0.1 * min(h - l for l, h in zip(lo, hi))))
                wm = CohFrictMat(label="wall", **self.mapping.yade_wall_params(
                    m["Ec"], m["nu_c"], m["rho"], w.get("mu", 0.0), w.get("young")))
                O.materials.append(wm)
                ids = O.bodies.append(utils.aabbWalls([lo, hi], thickness=t, material=wm))
                # aabbWalls order: x-, x+, y-, y+, z-, z+
                self.walls = {"ids": list(ids), "thickness": t}
            spheres = read_spheres(job, self.base)
            O.bodies.append([utils.sphere((x, y, z), r, material=grain) for x, y, z, r in spheres])
            O.tags[META_TAG] = json.dumps({"mode": self.mode, "eta": self.eta, "rho": self.rho,
                                           "walls": self.walls})
        from yade.wrapper import Sphere
        self.sphere_ids = [b.id for b in O.bodies if isinstance(b.shape, Sphere)]
        self.radius = {b.id: b.shape.radius for b in O.bodies if isinstance(b.shape, Sphere)}
        self.is_sphere = set(self.sphere_ids)
        self.Vs = sum(4.0 / 3.0 * math.pi * r ** 3 for r in self.radius.values())
        self.d50 = float(job.get("d50") or d50_by_mass(self.radius.values()))
        self._make_engines()
        O.dt = float(job["dt"])
        if "load_state" not in job and self.mode != "two_sphere":
            self._import_state()

    def _import_state(self):
        """Start from an exported DEM state: sphere velocities (``spheres_csv`` columns vx..wz)
        and the tangential forces and rolling moments of the contacts (``contacts_csv``); normal
        forces follow from the positions.  One step with every sphere blocked and at rest creates
        the interactions (Law2 zeroes the shear force of a contact in the step it is made), then
        the stored forces and moments are written into them and the spheres are released."""
        from yade import O
        from yade.minieigenHP import Vector3
        motion = read_sphere_motion(self.job, self.base)
        contacts = read_contacts(self.job, self.base)
        if motion is None and not contacts:
            return
        bodies = [O.bodies[i] for i in self.sphere_ids]
        for b in bodies:
            b.state.blockedDOFs = "xyzXYZ"
            b.state.vel = b.state.angVel = Vector3.Zero
        O.step()
        index = {bid: k for k, bid in enumerate(self.sphere_ids)}
        matched, unmatched = 0, 0
        for I in O.interactions:
            if not I.isReal or I.id1 not in index or I.id2 not in index:
                continue
            a, b = index[I.id1], index[I.id2]
            key = (a, b) if a < b else (b, a)
            if key not in contacts:
                unmatched += 1
                continue
            ft, mr = contacts[key]
            sign = 1.0 if a < b else -1.0  # the file's values act on sphere key[0]
            # Law2 applies -(normalForce + shearForce) to id1 and -moment to id1
            I.phys.shearForce = Vector3(*[-sign * v for v in ft])
            I.phys.moment_bending = Vector3(*[-sign * v for v in mr])
            matched += 1
        if self.roll_fix:
            self.fix_roll_caps()  # before the first real step: the native cap would clip moments
        for k, b in enumerate(bodies):
            b.state.blockedDOFs = ""
            if motion is not None:
                vx, vy, vz, wx, wy, wz = motion[k]
                b.state.vel, b.state.angVel = Vector3(vx, vy, vz), Vector3(wx, wy, wz)
        self.summary["import"] = {"contacts_in_file": len(contacts), "matched": matched,
                                  "yade_contacts_not_in_file": unmatched,
                                  "velocities": motion is not None}

    def _make_engines(self):
        from yade import O
        from yade.wrapper import (ForceResetter, InsertionSortCollider, Bo1_Sphere_Aabb,
                                  Bo1_Box_Aabb, InteractionLoop, Ig2_Sphere_Sphere_ScGeom6D,
                                  Ig2_Box_Sphere_ScGeom6D, Ip2_CohFrictMat_CohFrictMat_CohFrictPhys,
                                  Law2_ScGeom6D_CohFrictPhys_CohesionMoment, NewtonIntegrator,
                                  PyRunner)
        import __main__
        old_newton = [e for e in O.engines if isinstance(e, NewtonIntegrator)]
        self.newton = NewtonIntegrator(damping=float(self.job.get("damping", 0.2)),
                                       gravity=(0, 0, 0), label="newton")
        if self.mode == "periodic":
            # Newton adds (velGrad - prevVelGrad) x to velocities; a fresh integrator has
            # prevVelGrad = 0, which would add the affine field a second time after O.load().
            self.newton.prevVelGrad = (old_newton[0].prevVelGrad if old_newton
                                       else O.cell.velGrad)
        self.resetter = ForceResetter()
        self.collider = InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Box_Aabb()])
        self.iloop = InteractionLoop(
            [Ig2_Sphere_Sphere_ScGeom6D(
                avoidGranularRatcheting=bool(self.job.get("avoid_granular_ratcheting", True))),
             Ig2_Box_Sphere_ScGeom6D()],
            [Ip2_CohFrictMat_CohFrictMat_CohFrictPhys()],
            [Law2_ScGeom6D_CohFrictPhys_CohesionMoment(**self.mapping.LAW2_KWARGS)])
        self.roll_fix = self.job.get("roll_cap", "mean_radius") == "mean_radius"
        # PyRunner commands run in YADE's __main__ namespace.
        __main__._lammps_triax_fix_roll_caps = self.fix_roll_caps
        self.roll_runner = PyRunner(iterPeriod=int(self.job.get("roll_cap_every", 20)),
                                    command="_lammps_triax_fix_roll_caps()",
                                    dead=not self.roll_fix)
        self._set_controller(None)

    def _set_controller(self, controller):
        """Engine list with ``controller`` (a stress/strain controller or None) before Newton."""
        from yade import O
        O.engines = ([self.resetter, self.collider, self.iloop]
                     + ([controller] if controller is not None else [])
                     + [self.roll_runner, self.newton])
        self.controller = controller

    def fix_roll_caps(self):
        """maxRollPl := eta (r1 + r2)/2 on every sphere-sphere contact (Ip2 sets eta min(r1, r2)).

        Ip2 writes maxRollPl only when it creates a contact, so rewriting it every
        ``roll_cap_every`` steps leaves YADE's smaller cap only on contacts younger than that;
        they carry tiny forces and moments, and both caps scale with the same Fn.
        """
        from yade import O
        rad, half_eta = self.radius, 0.5 * self.eta
        for i in O.interactions:
            p = i.phys
            if p.momentRotationLaw:  # sphere-sphere (wall material has it off)
                p.maxRollPl = half_eta * (rad[i.id1] + rad[i.id2])

    @staticmethod
    def advance(n):
        """n steps, synchronously.  O.step() in a loop: O.run(n, True) costs ~40 ms per call
        (thread start and polling) on top of the steps themselves."""
        from yade import O
        step = O.step
        for _ in range(n):
            step()

    # -- measurements ------------------------------------------------------------------
    def box(self):
        """(Lx, Ly, Lz) of the sample: cell sizes, or distances between the walls' inner faces."""
        from yade import O
        if self.mode == "periodic":
            h = O.cell.hSize
            return h[0, 0], h[1, 1], h[2, 2]
        ids, t = self.walls["ids"], self.walls["thickness"]
        pos = [O.bodies[i].state.pos for i in ids]
        return tuple((pos[2 * a + 1][a] - 0.5 * t) - (pos[2 * a][a] + 0.5 * t) for a in range(3))

    def stresses(self):
        """(sxx, syy, szz) in Pa, compression positive."""
        from yade import O, utils
        if self.mode == "periodic":
            s = utils.getStress()
            return -s[0, 0], -s[1, 1], -s[2, 2]
        L = self.box()
        area = (L[1] * L[2], L[0] * L[2], L[0] * L[1])
        ids = self.walls["ids"]
        # Wall forces summed from the contacts (not O.forces, which is empty right after
        # O.load()).  Law2 applies -(Fn + Fs) to id1 and +(Fn + Fs) to id2.
        force = {w: [0.0, 0.0, 0.0] for w in ids}
        for i in O.interactions:
            for wid, sign in ((i.id1, -1.0), (i.id2, 1.0)):
                if wid in force:
                    f = i.phys.normalForce + i.phys.shearForce
                    for a in range(3):
                        force[wid][a] += sign * f[a]
        out = []
        for a in range(3):
            # under compression the min wall is pushed to -a, the max wall to +a
            f_lo, f_hi = force[ids[2 * a]][a], force[ids[2 * a + 1]][a]
            out.append(0.5 * (f_hi - f_lo) / area[a])
        return tuple(out)

    def coordination(self):
        from yade import O
        n = 0
        sph = self.is_sphere
        for i in O.interactions:
            if i.id1 in sph and i.id2 in sph and i.phys.normalForce.squaredNorm() > 0:
                n += 1
        return 2.0 * n / len(self.sphere_ids)

    # -- stages ------------------------------------------------------------------------
    def run(self):
        self.build()
        if self.mode == "two_sphere":
            self.run_two_sphere(self.stages[0])
        elif self.stages[0]["kind"] == "kinematic":
            self.run_kinematic(self.stages[0])
        else:
            with open(self.out_csv, "w", newline="") as f:
                self.writer = csv.writer(f)
                self.writer.writerow(HISTORY_COLUMNS)
                self.csv_file = f
                for st in self.stages:
                    self.run_stage(st)
        if self.job.get("save_state"):
            from yade import O
            O.save(resolve(self.job["save_state"], self.base))
        if self.job.get("packing_csv"):
            self.write_packing(resolve(self.job["packing_csv"], self.base))
        stem = os.path.splitext(self.out_csv)[0]
        with open(stem + ".summary.json", "w") as f:
            json.dump(self.summary, f, indent=2)

    def write_packing(self, path):
        """The spheres in lammps_triax.model.packing's CSV layout: '# box: xlo xhi ylo yhi zlo zhi', then
        x,y,z,radius at full precision (a periodic cell's origin is 0; centres wrapped into it)."""
        from yade import O
        L = self.box()
        if self.mode == "periodic":
            lo = (0.0, 0.0, 0.0)
        else:
            ids, t = self.walls["ids"], self.walls["thickness"]
            lo = tuple(O.bodies[ids[2 * a]].state.pos[a] + 0.5 * t for a in range(3))
        rows = ["# lammps_triax packing, written by YADE (yade_triax.py) at step %d" % O.iter,
                "# box: " + " ".join("%r %r" % (lo[a], lo[a] + L[a]) for a in range(3)), "x,y,z,radius"]
        for i in self.sphere_ids:
            b = O.bodies[i]
            x = [b.state.pos[a] for a in range(3)]
            if self.mode == "periodic":
                x = [v % L[a] for a, v in enumerate(x)]
            rows.append(",".join(repr(float(v)) for v in x + [self.radius[i]]))
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            f.write("\n".join(rows) + "\n")
        os.replace(tmp, path)

    def write_row(self, name, H0, V0, rate):
        from yade import O
        L = self.box()
        V = L[0] * L[1] * L[2]
        sxx, syy, szz = self.stresses()
        p = (sxx + syy + szz) / 3.0
        row = [O.iter, O.time, name, (H0 - L[2]) / H0, (V0 - V) / V0, V / self.Vs - 1.0,
               p / 1e3, (szz - 0.5 * (sxx + syy)) / 1e3, sxx / 1e3, syy / 1e3, szz / 1e3,
               self.coordination(), inertial_number(rate, self.d50, self.rho, p)]
        self.writer.writerow([repr(v) if isinstance(v, float) else v for v in row])
        self.csv_file.flush()
        return {"p": p, "s": (sxx, syy, szz), "eps_a": (H0 - L[2]) / H0}

    def _true_rate(self, st, H0):
        """Current true (logarithmic) compression rate of z."""
        rate = float(st["rate"])
        if st.get("rate_kind", "engineering") == "true":
            return rate
        return rate * H0 / self.box()[2]

    def run_stage(self, st):
        from yade import O, utils
        from yade.wrapper import PeriTriaxController, TriaxialStressController
        from yade.minieigenHP import Matrix3, Vector3
        kind = st["kind"]
        name = st.get("name", kind)
        every = int(st.get("output_every", 1000))
        max_steps = int(st.get("max_steps", 10 ** 7))
        rate = float(st["rate"]) if "rate" in st else None
        L0 = self.box()
        H0, V0 = L0[2], L0[0] * L0[1] * L0[2]
        it0, t_wall = O.iter, time.time()
        p0 = float(st.get("p0_Pa", 0.0))
        mr = float(st.get("max_strain_rate", 1.0 if kind == "isotropic" else 2.0 * (rate or 0)))

        # --- controller
        ctrl = None
        if self.mode == "periodic":
            if kind in ("isotropic", "drained"):
                ctrl = PeriTriaxController(globUpdate=1, label="ptc", dynCell=False)
                if kind == "isotropic":
                    ctrl.stressMask = 7
                    ctrl.goal = Vector3(-p0, -p0, -p0)
                    ctrl.maxStrainRate = Vector3(mr, mr, mr)
                else:
                    ctrl.stressMask = 3
                    # z strain goal far beyond the end: the rate is then maxStrainRate[2] exactly.
                    # Goals are log strains relative to refSize, i.e. log(trsf_zz).
                    zgoal = math.log(O.cell.trsf[2, 2]) + math.log(
                        max(1e-3, 1.0 - float(st["eps_a_end"]) - 0.2))
                    ctrl.goal = Vector3(-p0, -p0, zgoal)
                    ctrl.maxStrainRate = Vector3(mr, mr, self._true_rate(st, H0))
        else:
            ctrl = TriaxialStressController(
                internalCompaction=False, thickness=self.walls["thickness"],
                stiffnessUpdateInterval=1, computeStressStrainInterval=1, strainDamping=0.0,
                wall_left_id=self.walls["ids"][0], wall_right_id=self.walls["ids"][1],
                wall_bottom_id=self.walls["ids"][2], wall_top_id=self.walls["ids"][3],
                wall_back_id=self.walls["ids"][4], wall_front_id=self.walls["ids"][5])
            # TSC wall speed limit per wall; its steady-flow filter lets walls reach ~3.75x it.
            ctrl.max_vel = mr * (sum(L0) / 3.0) / 2.0 / 3.75 if mr > 0 else 1.0
            if kind == "isotropic":
                ctrl.stressMask = 7
                ctrl.goal1 = ctrl.goal2 = ctrl.goal3 = -p0
            elif kind == "drained":
                ctrl.stressMask = 3
                ctrl.goal1 = ctrl.goal2 = -p0
                ctrl.goal3 = -self._true_rate(st, H0)
            else:
                ctrl.stressMask = 0
                r = self._true_rate(st, H0)
                ctrl.goal1 = ctrl.goal2 = 0.5 * r
                ctrl.goal3 = -r
        self._set_controller(ctrl)
        if self.mode == "periodic" and kind == "undrained":
            r = self._true_rate(st, H0)
            O.cell.velGrad = Matrix3(0.5 * r, 0, 0, 0, 0.5 * r, 0, 0, 0, -r)

        # --- run in chunks of output_every steps, one row after each
        # stage-start row: contact forces live in the interactions' phys and survive O.load()
        self.write_row(name, H0, V0, rate)
        reason = "max_steps"
        eps_end = float(st.get("eps_a_end", 0.0))
        while O.iter - it0 < max_steps:
            n = min(every, max_steps - (O.iter - it0))
            if kind in ("drained", "undrained"):
                # land on eps_a_end: engineering strain grows by about rate*dt per step
                eps_now = (H0 - self.box()[2]) / H0
                per_step = self._true_rate(st, H0) * O.dt * self.box()[2] / H0
                n = max(1, min(n, int(math.ceil((eps_end - eps_now) / per_step - 1e-9))))
            self.advance(n)
            res = self.write_row(name, H0, V0, rate)
            if kind == "isotropic":
                ok = all(abs(s - p0) <= float(st.get("tol", 0.01)) * p0 for s in res["s"])
                if ok and utils.unbalancedForce() <= float(st.get("unbalanced", 0.01)):
                    reason = "converged"
                    break
            else:
                if res["eps_a"] >= eps_end - 1e-12:
                    reason = "eps_a_end"
                    break
                r = self._true_rate(st, H0)
                if self.mode == "periodic":
                    if kind == "drained":
                        ctrl.maxStrainRate = Vector3(mr, mr, r)
                    else:
                        O.cell.velGrad = Matrix3(0.5 * r, 0, 0, 0, 0.5 * r, 0, 0, 0, -r)
                elif kind == "drained":
                    ctrl.goal3 = -r
                else:
                    ctrl.goal1 = ctrl.goal2 = 0.5 * r
                    ctrl.goal3 = -r
        # Leave the boundaries at rest, so that the next stage (or a saved state) starts
        # without the last imposed motion.  A velGrad assignment only takes effect in Newton,
        # after the cell has moved once more with the old one: hence the one extra step.
        self._set_controller(None)
        if self.mode == "periodic":
            O.cell.velGrad = Matrix3.Zero
            O.step()
        else:
            for i in self.walls["ids"]:
                O.bodies[i].state.vel = Vector3.Zero
        wall = time.time() - t_wall
        steps = O.iter - it0
        self.summary["stages"].append({"name": name, "kind": kind, "reason": reason,
                                       "steps": steps, "wall_s": wall,
                                       "steps_per_s": steps / wall if wall > 0 else None,
                                       "unbalanced": utils.unbalancedForce()})
        print(f"[yade_triax] stage {name}: {reason} after {steps} steps, {wall:.1f} s", flush=True)

    def run_kinematic(self, st):
        """The cell deforms with a constant velocity gradient (``vel_grad``, 3x3, 1/s) for ``steps``
        steps; the spheres move freely (give them a huge density for a purely affine motion).
        The contacts are written at the end (columns CONTACT_COLUMNS: file-order sphere indices
        i < j, normal and tangential force and rolling moment on sphere i)."""
        from yade import O
        from yade.minieigenHP import Matrix3
        g = [float(v) for row in st["vel_grad"] for v in row]
        t_wall = time.time()
        if st.get("linear"):
            # constant dL/dt = vel_grad L0 (an engineering rate, as fix deform erate): the gradient
            # set before a step moves the cell at the start of the next one
            L0 = [O.cell.hSize[k, k] for k in range(3)]
            for _ in range(int(st["steps"])):
                O.cell.velGrad = Matrix3(*[g[3 * a + b] * (L0[b] / O.cell.hSize[b, b]) for a in range(3) for b in range(3)])
                O.step()
        else:
            O.cell.velGrad = Matrix3(*g)
            self.advance(int(st["steps"]))
        index = {bid: k for k, bid in enumerate(self.sphere_ids)}
        rows = []
        for I in O.interactions:
            if not I.isReal or I.id1 not in index or I.id2 not in index:
                continue
            a, b = index[I.id1], index[I.id2]
            p = I.phys
            # on id1: -(normalForce + shearForce) and -moment (Law2)
            fn, ft, mr = -p.normalForce, -p.shearForce, -p.moment_bending
            if a > b:
                a, b, fn, ft, mr = b, a, -fn, -ft, -mr
            rows.append([a, b, *[fn[k] for k in range(3)], *[ft[k] for k in range(3)], *[mr[k] for k in range(3)]])
        rows.sort()
        with open(self.out_csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(CONTACT_COLUMNS)
            for r in rows:
                w.writerow([repr(float(v)) if isinstance(v, float) else v for v in r])
        self.summary["stages"].append({"name": st.get("name", "kinematic"), "kind": "kinematic", "reason": "steps",
                                       "steps": int(st["steps"]), "wall_s": time.time() - t_wall,
                                       "cell": [O.cell.hSize[k, k] for k in range(3)]})

    def run_two_sphere(self, st):
        from yade import O
        from yade.minieigenHP import Vector3
        if len(self.sphere_ids) != 2:
            raise ValueError("two_sphere needs exactly two spheres")
        mo = st.get("motion", {})
        vec = lambda k: Vector3(*[float(v) for v in mo.get(k, (0.0, 0.0, 0.0))])  # noqa: E731
        v1, v2 = vec("vel1"), vec("vel2")
        w1 = vec("ang_vel1")
        w2 = vec("ang_vel2") if "ang_vel2" in mo else vec("rotate_ang_vel")
        b1, b2 = (O.bodies[i] for i in self.sphere_ids)
        for b, v, w in ((b1, v1, w1), (b2, v2, w2)):
            b.state.blockedDOFs = "xyzXYZ"  # kinematics prescribed: Newton keeps vel and angVel
            b.state.vel, b.state.angVel = v, w
        n = (b2.state.pos - b1.state.pos).normalized()
        dv, dw = v2 - v1, w2 - w1
        v_t = (dv - n.dot(dv) * n).norm()
        w_b = (dw - n.dot(dw) * n).norm()
        steps = int(mo.get("steps", st.get("max_steps", 100)))
        t_wall = time.time()
        with open(self.out_csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(TWO_SPHERE_COLUMNS)
            for k in range(1, steps + 1):
                O.step()
                i = O.interactions[b1.id, b2.id] if O.interactions.has(b1.id, b2.id) else None
                if i is None or not i.isReal:
                    row = [O.iter] + [0.0] * 6 + [O.time, 0.0, v_t * k * O.dt, w_b * k * O.dt,
                                                  0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
                else:
                    p, g = i.phys, i.geom
                    m = p.moment_bending
                    # max_roll_pl: the value the law used in step k (Ip2's in step 1)
                    row = [O.iter, p.normalForce.norm(), p.shearForce.norm(), m[0], m[1], m[2],
                           m.norm(), O.time, g.penetrationDepth, v_t * k * O.dt,
                           w_b * k * O.dt, p.kn, p.ks, p.kr, p.maxRollPl, p.ktw,
                           p.moment_twist.norm()]
                w.writerow([repr(v) if isinstance(v, float) else v for v in row])
                # rewritten after step k, so steps k+1 on use the target cap
                if self.roll_fix:
                    self.fix_roll_caps()
        wall = time.time() - t_wall
        self.summary["stages"].append({"name": st.get("name", "two_sphere"), "kind": "two_sphere",
                                       "reason": "steps", "steps": steps, "wall_s": wall})


def main(argv):
    if len(argv) < 2:
        print("usage: yade -n -x yade_triax.py job.json", file=sys.stderr)
        return 2
    job_path = os.path.abspath(argv[1])
    with open(job_path) as f:
        job = json.load(f)
    YadeTriaxJob(job, os.path.dirname(job_path)).run()
    return 0


if _in_yade() and __name__ == "__main__":
    sys.exit(main(sys.argv))
