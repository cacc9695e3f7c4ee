"""A stage's restart file carries the full contact state into a fresh LAMMPS instance.

Trap of this LAMMPS build: after ``read_restart``, ``pair granular`` has a zero neighbour
cutoff and contacts silently vanish.  Re-issuing every ``pair_coeff ... cutoff`` (what
``setup.lmp.j2`` does with ``ctx.restart_file``, through ``runner.continue_from_restart``)
restores it.  The checks compare the state before writing with the state read back,
contact by contact: p′, q, Z and the normal, tangential (history) and rolling forces.
"""
import numpy as np
import pytest

from lammps_triax.lammps.mpi import lammps_module
from lammps_triax.lammps.driver import LammpsSession
from lammps_triax.lammps.plan import build_plan
from lammps_triax.runs.runner import continue_from_restart
from lammps_triax.model.specs import Drained

from conftest import fast_compress, small_spec


def contact_state(lmp) -> dict:
    """p′, q, Z and every contact's forces, rows sorted by (owner id, other id).

    Columns of ``pair/local`` for ``pair granular``: fx fy fz the normal force, p1–p3 the
    tangential force (from the stored tangential spring), p5–p7 the rolling pseudo-force.
    ``cutoff radius`` keeps touching pairs only.
    """
    lm = lammps_module()
    lmp.commands_list(["compute rs_f all pair/local fx fy fz p1 p2 p3 p5 p6 p7 cutoff radius",
                       "compute rs_p all property/local patom1 patom2 cutoff radius", "run 0 post no"])
    f = np.array(lmp.numpy.extract_compute("rs_f", lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_ARRAY), copy=True)
    ids = np.array(lmp.numpy.extract_compute("rs_p", lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_ARRAY), copy=True).astype(int)
    order = np.lexsort((ids[:, 1], ids[:, 0]))
    lmp.commands_list(["uncompute rs_f", "uncompute rs_p"])
    v = {k: float(lmp.extract_variable(k)) for k in ("p", "q", "Z")}
    return dict(v, ids=ids[order], fn=f[order, 0:3], ft=f[order, 3:6], fr=f[order, 6:9])


def assert_same_contacts(a: dict, b: dict) -> None:
    for k in ("p", "q", "Z"):
        assert a[k] == b[k], (k, a[k], b[k])
    np.testing.assert_array_equal(a["ids"], b["ids"])   # same contacts, same owners
    for k in ("fn", "ft", "fr"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def atoms_state(lmp) -> dict:
    """Positions, velocities and spins of every atom, rows sorted by atom id (no pair->single() call)."""
    n = lmp.extract_setting("nlocal")
    ids = np.array(lmp.numpy.extract_atom("id")[:n], copy=True)
    order = np.argsort(ids)
    out = {k: np.array(lmp.numpy.extract_atom(k)[:n], copy=True)[order] for k in ("x", "v", "omega")}
    out["p"] = float(lmp.extract_variable("p"))
    return out


CONTINUE = 3000  # steps run after the restart point, with the setup's integrator and damping in a fixed cell


@pytest.fixture(scope="module")
def before_after(tmp_path_factory):
    """Compress then shear a little (tangential springs loaded); the state at the restart point and
    after CONTINUE more steps, in the original instance and in a fresh one read from the restart.

    Both instances do the same things after the restart point (the contact extraction calls
    pair->single(), which is not free of side effects), so their trajectories must agree bit by bit.
    """
    folder = tmp_path_factory.mktemp("restart")
    plan = build_plan(small_spec(n=200, mu_prep=0.3, stages=(fast_compress(), Drained(rate=0.5, eps_a_end=0.01))))
    out = {}
    s = LammpsSession(plan, folder)
    s.setup()
    for st in plan.stages:
        s.run_stage(st)
    out["before"] = contact_state(s.lmp)
    s.execute(f"run {CONTINUE}")
    out["continued"] = atoms_state(s.lmp)
    s.close()
    s2 = LammpsSession(plan, folder, log_name="log.restart.lammps")
    continue_from_restart(s2, "stage2_drained.restart", after_stage=2)
    out["after"] = contact_state(s2.lmp)
    s2.execute(f"run {CONTINUE}")
    out["continued_from_restart"] = atoms_state(s2.lmp)
    s2.close()
    return out


def test_restart_keeps_p_q_Z_and_every_contact_force(before_after):
    before, after = before_after["before"], before_after["after"]
    assert len(before["ids"]) > 200 and before["Z"] > 3
    # the shear has loaded the tangential and rolling springs: the check is not vacuous
    ft = np.linalg.norm(before["ft"], axis=1)
    fn = np.linalg.norm(before["fn"], axis=1)
    assert np.median(ft / fn) > 0.05 and np.abs(before["fr"]).max() > 0
    assert_same_contacts(before, after)


def test_run_continued_from_restart_is_bitwise_identical(before_after):
    a, b = before_after["continued"], before_after["continued_from_restart"]
    assert a["p"] == b["p"]
    for k in ("x", "v", "omega"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    # the packing moved in those steps (the comparison is not of a frozen state)
    assert not np.array_equal(a["v"], 0 * a["v"])


def test_stage_that_opens_with_a_stress_runs_after_a_restart(tmp_path_factory, before_after):
    """An undrained stage evaluates p′ when it opens; after read_restart the computes must be
    initialised first (continue_from_restart primes them with 'run 0'), else LAMMPS refuses."""
    from lammps_triax.model.specs import Undrained
    folder = next(p for p in tmp_path_factory.getbasetemp().glob("restart*") if (p / "stage2_drained.restart").exists())
    plan = build_plan(small_spec(n=200, mu_prep=0.3, stages=(fast_compress(), Drained(rate=0.5, eps_a_end=0.01),
                                                             Undrained(rate=0.5, eps_a_end=0.002))))
    s = LammpsSession(plan, folder, log_name="log.undrained.lammps")
    continue_from_restart(s, "stage2_drained.restart", after_stage=2)
    res = s.run_stage(plan.stages[2])
    s.close()
    assert res.state["eps_a"] == pytest.approx(0.002, rel=1e-3)
    assert abs(res.state["eps_v"]) < 1e-12           # constant volume
    assert res.state["p"] == pytest.approx(before_after["before"]["p"], rel=0.5)
