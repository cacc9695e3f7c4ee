"""Affine periodic-cell kinematics (``numerics.remap = "affine"``): YADE's cell, in LAMMPS.

YADE's periodic cell (``Cell.homoDeform``, ``NewtonIntegrator``) gives every particle the
cell's velocity field: v = u + L (x − c), L the velocity gradient, u the fluctuation.  Contacts
then see the full relative motion in their tangential and rolling springs (images across the
boundary too: their velocity differs by L h), and the Cundall damping acts on u only
(``bodyFluctuationVel``).  LAMMPS' two choices each get one half wrong:

* ``fix deform remap x`` maps positions affinely and keeps v = u: damping is right, but the
  tangential springs miss the affine part of the relative velocity, (L l)_t for a branch l;
* ``remap v`` moves only the box and shifts image velocities by the box rate: right for the
  springs if the particles carry the field, but LAMMPS gives them none when a servo changes the
  rate (and ``fix deform/pressure`` of this build stores that rate as a strain rate, wrong for
  remap v), and ``fix damping/cundall`` damps the streaming velocity too.

"affine" builds YADE's scheme from ``fix deform ... variable ... remap v`` and a per-atom force
(templates/kinematics.j2 has the step-by-step timing).  With G = R_n/L_{n+1} the field the
particles carry (the box rate they were given, diagonal plus xz for simple shear), K = (G_next −
G)/dt the change to the rate the box takes next, u = v − G (x − c) and f the contact force, the force added is

    F = m [(K − G²)(x − c) + G v] − γ f sgn(f (u + f dt/(2m)))          (per component)

i.e. the impulse m K (x − c) dt that moves the field to the box's next rate (YADE: ``vel +=
dVelGrad·pos``), the convective term m G u that keeps u free of the affine motion for a box
whose length grows linearly (YADE's ``prevVelGrad·vel`` for its exponential one), and YADE's
second-order Cundall damping of u (``cundallDamp2nd``).  Rotations carry no field (diagonal L),
so ``fix damping/cundall 0 γ`` keeps the angular damping.

Evidence (tests/test_yade_crosscheck.py, analysis/yade_crosscheck.py): a periodic 108-sphere
cluster compressed affinely gives every contact force of YADE to 5e-7 with "affine", no
tangential force at all with remap x; 1000-sphere dense and loose samples (means of 3 seeds)
sheared from the same state in both codes: initial stiffness within 0.6 % (remap x 27–31 % low),
q at 1, 2, 5 % within 2.1 % (remap x 12–20 % low, remap v drained 14–25 % low), eps_v at 5 %
within 0.013 % (remap x 0.4 %, remap v 0.65–0.9 % off).

This module holds the Python side: the driver's ``fix external`` callback computes F with the
operations of the atom-style variables ``k_f*`` of the template in the same order, so the
Python-driven run and the exported deck (which uses the variables) agree to the last bit
(tests/test_export.py).  :func:`affine_force` is that formula in numpy; the callback runs a
numba-compiled loop of the same operations (:func:`compiled_kernel`, bit for bit the same:
tests/test_kinematics_kernel.py) because at a few hundred particles numpy's per-call cost was a
third of the step.
"""
from __future__ import annotations

import ctypes
import time
from typing import Optional

import numpy as np

FIX_ID = "kin"       # templates/kinematics.j2: fix kin (external or addforce)
RATE_FIX = "kR"      # templates/kinematics.j2: the box's next rates R_{n+1} (x, y, z[, xz])


def affine_force(x, v, f, m, c, G, A, gamma, hdt, Gxz=0.0, Axz=0.0, out=None):
    """F = m [A (x − c) + G v] − γ f sgn(f (v − G (x − c) + hdt f/m)), A = K − G² (module docstring).

    ``x, v, f``: (n, 3); ``m``: (n,); ``c, G, A``: (3,); with a tilt the x component also gets
    A_xz (z − c_z) + G_xz v_z in the field part and − G_xz (z − c_z) in u.  Operation order is
    that of ``k_f*`` in templates/kinematics.j2 (LAMMPS evaluates its formulas left to right).
    This numpy form is the reference; the callback uses :func:`compiled_kernel` where numba is
    installed (the same operations per element, bit for bit: tests/test_kinematics_kernel.py).
    """
    m1 = m[:, None]
    d = x - c
    if Gxz == 0.0 and Axz == 0.0:
        field = m1 * (A * d + G * v)
        w = f * ((v - G * d) + (hdt * f) / m1)
    else:
        field = np.empty_like(d)
        field[:, 1:] = m1 * (A[1:] * d[:, 1:] + G[1:] * v[:, 1:])
        field[:, 0] = m * ((((A[0] * d[:, 0]) + (Axz * d[:, 2])) + (G[0] * v[:, 0])) + (Gxz * v[:, 2]))
        u = v - G * d
        u[:, 0] = (v[:, 0] - G[0] * d[:, 0]) - Gxz * d[:, 2]
        w = f * (u + (hdt * f) / m1)
    damp = (gamma * f) * np.where(w >= 0, 1.0, -1.0)
    if out is None:
        return field - damp
    np.subtract(field, damp, out=out)
    return out


def _kernel_source(x, v, f, m, c, G, A, gamma, hdt, Gxz, Axz, out):
    """:func:`affine_force` one element at a time (compiled by :func:`compiled_kernel`): the
    same operations in the same order; numba does not contract a*b + c into an FMA or reorder
    sums unless told to (no fastmath), so every result is the same double."""
    tilt = not (Gxz == 0.0 and Axz == 0.0)       # affine_force's branch
    for i in range(x.shape[0]):
        mi = m[i]
        for k in range(3):
            d = x[i, k] - c[k]
            if tilt and k == 0:
                dz = x[i, 2] - c[2]
                field = mi * ((((A[0] * d) + (Axz * dz)) + (G[0] * v[i, 0])) + (Gxz * v[i, 2]))
                u = (v[i, 0] - G[0] * d) - Gxz * dz
            else:
                field = mi * (A[k] * d + G[k] * v[i, k])
                u = v[i, k] - G[k] * d
            w = f[i, k] * (u + (hdt * f[i, k]) / mi)
            damp = gamma * f[i, k]
            if not w >= 0.0:               # np.where(w >= 0, 1, -1): NaN takes −1 too
                damp = damp * -1.0
            out[i, k] = field - damp


_KERNEL: list = []


def compiled_kernel():
    """The numba-compiled :func:`_kernel_source`, or None without numba (then numpy's
    :func:`affine_force`: the same numbers, about ten times the cost at a few hundred particles).
    Compiled once per process (cached on disk by numba), at the first stage that needs it."""
    if not _KERNEL:
        try:
            import numba
        except ImportError:
            _KERNEL.append(None)
        else:
            _KERNEL.append(numba.njit(cache=True, nogil=True)(_kernel_source))
    return _KERNEL[0]


def _g(x: float) -> float:
    """The value a template writes for ``x`` (render._g: 12 significant digits)."""
    from lammps_triax.lammps.render import _g as fmt
    return float(fmt(x))


_XFIX = ctypes.CFUNCTYPE(ctypes.POINTER(ctypes.c_double), ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int,
                         ctypes.c_int, ctypes.c_int, ctypes.c_int)
_XATOM = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_void_p, ctypes.c_char_p)
_FREE = ctypes.CFUNCTYPE(None, ctypes.c_void_p)


class AffineCallback:
    """``fix external`` callback of templates/kinematics.j2 for one stage.

    The field G is the rate given the call before (what LAMMPS' ``fix kP`` keeps), the next rates
    come from ``fix kR``; everything else is the template's arithmetic.
    """

    def __init__(self, lmp, damping: float, dt: float, tilt: bool):
        self.lmp = lmp
        self.gamma = _g(damping)
        self.hdt = _g(0.5 * dt)
        self.dt = float(lmp.extract_global("dt"))
        self.s0 = int(round(lmp.extract_variable("k_s0")))
        self.tilt = tilt
        # ctypes swallows an exception raised in a callback (the run would go on as if nothing
        # happened): the first one is kept here and the driver re-raises it after the chunk
        self.error: Optional[BaseException] = None
        self.seconds = 0.0      # time spent in the callback (the bench's hot-spot profile)
        self.prev: Optional[tuple] = None
        self.c: Optional[np.ndarray] = None
        # direct views of the box (members of LAMMPS' Domain: fixed addresses) and a cache of
        # numpy views of the per-atom arrays (re-made when LAMMPS reallocates them)
        lib, h = lmp.lib, lmp.lmp
        self._h = h
        lib.lammps_extract_global.restype = ctypes.c_void_p
        self._lo = np.frombuffer((ctypes.c_double * 3).from_address(lib.lammps_extract_global(h, b"boxlo")))
        self._hi = np.frombuffer((ctypes.c_double * 3).from_address(lib.lammps_extract_global(h, b"boxhi")))
        self._xz = ctypes.c_double.from_address(lib.lammps_extract_global(h, b"xz"))
        self._views: dict = {}
        self._kernel = compiled_kernel()
        # private prototypes of the two library calls made every step: their own restype and
        # argtypes (the lammps module resets those of lib.* between calls), no per-call set-up
        self._xfix = _XFIX(("lammps_extract_fix", lib))
        self._xatom = _XATOM(("lammps_extract_atom", lib))
        self._free = _FREE(("lammps_free", lib))
        self._rate_id = RATE_FIX.encode()
        # the callback gets x and f as plain addresses (double**), not ctypes pointer objects (their
        # casts cost more than the force arithmetic); so it is registered with its own prototype
        proto = ctypes.CFUNCTYPE(None, ctypes.py_object, lmp.c_bigint, ctypes.c_int, ctypes.c_void_p,
                                 ctypes.c_void_p, ctypes.c_void_p)
        setter = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, proto, ctypes.py_object)(
            ("lammps_set_fix_external_callback", lib))
        self._cfunc = proto(self._raw)  # keep a reference: LAMMPS holds the pointer
        setter(h, FIX_ID.encode(), self._cfunc, None)

    def _atom(self, name: bytes, n: int, cols: int):
        p = self._xatom(self._h, name)
        addr = ctypes.c_void_p.from_address(p).value if cols else p  # double** -> its data; double* as is
        return self._view(addr, n, cols)

    def _view(self, addr: int, n: int, cols: int):
        key = (addr, n, cols)
        v = self._views.get(key)
        if v is None:
            buf = (ctypes.c_double * (n * max(cols, 1))).from_address(addr)
            v = np.frombuffer(buf).reshape(n, cols) if cols else np.frombuffer(buf)
            if len(self._views) > 64:
                self._views.clear()
            self._views[key] = v
        return v

    def _raw(self, _caller, step, nlocal, _tag, x_pp, f_pp):
        t0 = time.perf_counter()
        try:
            self._forces(step, nlocal, x_pp, f_pp)
        except BaseException as exc:  # noqa: BLE001 - SIGTERM's Terminated arrives here too
            if self.error is None:
                self.error = exc
        self.seconds += time.perf_counter() - t0

    def _forces(self, step, nlocal, x_pp, f_pp):
        n = int(nlocal)
        lo, hi = self._lo, self._hi
        lo0, lo1, lo2 = lo.tolist()
        hi0, hi1, hi2 = hi.tolist()
        L0, L1, L2 = hi0 - lo0, hi1 - lo1, hi2 - lo2
        dt = self.dt
        on = 1.0 if step > self.s0 else 0.0
        on2 = step > self.s0 + 1
        xfix, h, rid, free = self._xfix, self._h, self._rate_id, self._free
        R = []
        for i in range(4 if self.tilt else 3):   # fix kR's vector (lammps_extract_fix allocates each value)
            p = xfix(h, rid, 0, 1, i, 0)
            R.append(p[0])
            free(p)
        # the field the particles carry: the rates they were given the step before (fix kP)
        P = self.prev if self.prev is not None else [0.0] * len(R)
        self.prev = R
        # the template's equal-style variables k_G*, k_A*, k_c*, in Python floats (three values:
        # numpy's per-call cost would exceed the arithmetic; IEEE results are the same); a reference
        # v_name to one inside another formula reads it back as text with 15 digits (LAMMPS
        # Variable::retrieve), so do we
        G0, G1, G2 = _r15_3(P[0] / L0, P[1] / L1, P[2] / L2) if on2 else (0.0, 0.0, 0.0)
        A = _r15_3(on * (R[0] / L0 - G0) / dt - G0 * G0, on * (R[1] / L1 - G1) / dt - G1 * G1,
                   on * (R[2] / L2 - G2) / dt - G2 * G2)
        Gxz = Axz = 0.0
        if self.tilt:
            xz = self._xz.value
            Gxz = _r15((P[3] - G0 * xz) / L2) if on2 else 0.0
            Axz = _r15(on * (((R[3] - (R[0] / L0) * xz) / L2) - Gxz) / dt - Gxz * (G0 + G2))
        if self.c is None:  # fix deform keeps the centre of the box where it is
            self.c = _r15(0.5 * (lo + hi))
        view = self._view
        x = view(ctypes.c_void_p.from_address(x_pp).value, n, 3)
        out = view(ctypes.c_void_p.from_address(f_pp).value, n, 3)
        v = self._atom(b"v", n, 3)
        f = self._atom(b"f", n, 3)
        m = self._atom(b"rmass", n, 0)
        G = np.array((G0, G1, G2))
        if self._kernel is not None:
            self._kernel(x, v, f, m, self.c, G, np.array(A), self.gamma, self.hdt, Gxz, Axz, out)
        else:
            affine_force(x, v, f, m, self.c, G, np.array(A), self.gamma, self.hdt, Gxz, Axz, out=out)


def _r15(a):
    """A value as LAMMPS reads an equal-style variable back inside another formula ("%.15g")."""
    if isinstance(a, float) or np.ndim(a) == 0:
        return float("%.15g" % a)
    return np.array(_r15_3(a[0], a[1], a[2]))


def _r15_3(a: float, b: float, c: float) -> list:
    """:func:`_r15` of three values with one formatting call (the callback does this every step)."""
    return [float(t) for t in ("%.15g %.15g %.15g" % (a, b, c)).split()]


def _lammps():
    from lammps_triax.lammps.mpi import lammps_module
    return lammps_module()


def attach(lmp, ctx: dict) -> Optional[AffineCallback]:
    """Give the stage's ``fix kin`` (style external) its callback; None if the stage has none."""
    if ctx.get("remap") != "affine" or ctx.get("affine_forces") != "callback" or not lmp.has_id("fix", FIX_ID):
        return None
    lm = _lammps()
    tilt = lmp.extract_fix("kP", lm.LMP_STYLE_GLOBAL, lm.LMP_SIZE_VECTOR) == 4  # kP also keeps the xz rate
    return AffineCallback(lmp, ctx["damping"], ctx["dt"], tilt)
