"""Contact-law mapping checked against two-sphere LAMMPS runs (independent: analytic formulas)."""
import math

import numpy as np
import pytest

from lammps_triax.lammps.mpi import lammps_module
from lammps_triax.model.contact import (all_pairs, normal_stiffness, pair_params, rolling_moment_cap_coefficient,
                                  rolling_stiffness)
from lammps_triax.lammps.render import environment

EC, NU, MU, BETA, ETA = 200e6, 0.3, 0.5, 0.05, 0.25
R1, R2 = 0.004, 0.006
DT = 1e-7


def two_spheres(delta, r1=R1, r2=R2, mu=MU):
    """Two spheres along z with overlap delta; pair_coeff lines from the project's template macro."""
    pp = pair_params(1, 2, r1, r2, EC, NU, mu, BETA, ETA, cutoff=0.03)
    pairs = [pair_params(1, 1, r1, r1, EC, NU, mu, BETA, ETA, 0.03), pp, pair_params(2, 2, r2, r2, EC, NU, mu, BETA, ETA, 0.03)]
    coeffs = environment().get_template("macros.j2").make_module({"ctx": {}}).pair_coeffs(pairs, mu)
    L = lammps_module().lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    L.commands_list(["units si", "atom_style sphere", "boundary f f f", "comm_modify vel yes", "newton on",
                     "region b block -0.05 0.05 -0.05 0.05 -0.05 0.05", "create_box 2 b",
                     "create_atoms 1 single 0 0 0", f"create_atoms 2 single 0 0 {r1 + r2 - delta}",
                     f"set type 1 diameter {2 * r1}", f"set type 2 diameter {2 * r2}", "set group all density 2650",
                     "pair_style granular"])
    L.commands_string(str(coeffs))
    L.commands_list([f"timestep {DT}", "thermo_style custom step", "run 0"])
    return L, pp


def test_stiffness_formulas():
    assert normal_stiffness(EC, R1, R2) == pytest.approx(2 * EC * R1 * R2 / (R1 + R2), rel=1e-15)
    ks = NU * normal_stiffness(EC, R1, R2)
    assert rolling_stiffness(BETA, ks, R1, R2) == pytest.approx(BETA * ks * R1 * R2)
    assert rolling_moment_cap_coefficient(ETA, R1, R2) == pytest.approx(ETA * (R1 + R2) / 2)
    pairs = all_pairs([R1, R2, 0.005], EC, NU, MU, BETA, ETA)
    assert [(p.i, p.j) for p in pairs] == [(1, 1), (1, 2), (1, 3), (2, 2), (2, 3), (3, 3)]
    assert all(p.cutoff == pytest.approx(2 * 0.006) for p in pairs)


def test_normal_force_is_kn_times_overlap():
    delta = 1e-5
    L, pp = two_spheres(delta)
    f = L.numpy.extract_atom("f")
    expected = 2 * EC * R1 * R2 / (R1 + R2) * delta
    assert f[1][2] == pytest.approx(expected, rel=1e-6)
    assert f[0][2] == pytest.approx(-expected, rel=1e-6)


def _rolling(L, w, n, r1=R1, r2=R2):
    # pure rolling: surface velocities at the contact cancel (r1 ω1 = −r2 ω2), so no sliding
    L.command(f"set atom 2 omega {w} 0 0")
    L.command(f"set atom 1 omega {-w * r2 / r1} 0 0")
    L.command(f"run {n}")
    theta = (w + w * r2 / r1) * n * DT
    return L.numpy.extract_atom("torque"), L.numpy.extract_atom("f"), theta


def test_rolling_moment_elastic_is_kr_theta():
    delta = 1e-5
    L, pp = two_spheres(delta)
    tq, f, theta = _rolling(L, 1.0, 1000)
    kr = BETA * NU * normal_stiffness(EC, R1, R2) * R1 * R2
    assert abs(tq[1][0]) == pytest.approx(kr * theta, rel=1e-6)
    assert tq[1][0] == pytest.approx(-tq[0][0], rel=1e-9)   # equal and opposite
    assert tq[1][0] < 0                                     # opposes the rotation of sphere 2
    assert abs(f[1][0]) + abs(f[1][1]) < 1e-12 * abs(f[1][2])  # no sliding force


def test_rolling_moment_cap_is_eta_rbar_fn():
    delta = 1e-5
    L, pp = two_spheres(delta)
    tq, f, theta = _rolling(L, 200.0, 3000)
    fn = normal_stiffness(EC, R1, R2) * delta
    cap = ETA * (R1 + R2) / 2 * fn
    kr = BETA * NU * normal_stiffness(EC, R1, R2) * R1 * R2
    assert kr * theta > 2 * cap                      # really beyond the cap
    assert abs(tq[1][0]) == pytest.approx(cap, rel=1e-6)


def test_tangential_stiffness_and_coulomb_cap():
    delta = 1e-5
    L, pp = two_spheres(delta)
    v, n = 1e-3, 100
    L.command(f"set atom 2 vx {v}")
    L.command(f"run {n} pre no")  # atoms do not move (no integrator): pure tangential displacement
    ft = L.numpy.extract_atom("f")[1][0]
    ks = NU * normal_stiffness(EC, R1, R2)
    assert abs(ft) == pytest.approx(ks * v * n * DT, rel=1e-6)
    L.command("run 200000 pre no")  # displacement beyond μ Fn / ks
    ft = L.numpy.extract_atom("f")[1][0]
    assert abs(ft) == pytest.approx(MU * normal_stiffness(EC, R1, R2) * delta, rel=1e-6)
