"""Rigid walls: the wall servo, strain control, constant volume, cyclic loading, restarts and
the inner (wall-free) measures, on small samples (200 spheres)."""
import json
from pathlib import Path

import numpy as np
import pytest

from lammps_triax.postprocess.history import read_history
from lammps_triax.model.specs import Cyclic, DSS, Drained, Equilibrate, Sample, Undrained, Walls
from lammps_triax.model.validation import SpecError

from conftest import fast_compress, small_spec

P0 = 200e3


def walls_sample(mu_prep=0.3, **kw):
    return Sample(n=200, mu_prep=mu_prep, boundary="walls", walls=Walls(inner_cutoff=1.0, **kw))


@pytest.fixture(scope="module")
def wall_runs(tmp_path_factory):
    """Drained, undrained and cyclic runs between walls (one compression each, 200 spheres)."""
    from lammps_triax.runs.runner import run_spec
    base = tmp_path_factory.mktemp("walls")
    specs = {
        "drained": small_spec("wd", sample=walls_sample(mu_prep=0.2),
                              stages=(fast_compress(), Equilibrate(), Drained(rate=0.5, eps_a_end=0.03))),
        "undrained": small_spec("wu", sample=walls_sample(mu_prep=0.1),
                                stages=(fast_compress(), Undrained(rate=0.5, eps_a_end=0.02, lateral="equal_stress"))),
        "cyclic": small_spec("wc", sample=walls_sample(mu_prep=0.1),
                             stages=(fast_compress(), Cyclic(q_amp=40e3, rate=0.5, max_cycles=1))),
    }
    for k, spec in specs.items():
        run_spec(spec, base / k, progress=False)
    return {k: base / k for k in specs}


def stages_of(folder):
    return {s["label"]: s for s in json.loads((Path(folder) / "run.json").read_text())["stages"]}


def test_walls_hold_the_target_stress_at_the_end_of_compression(wall_runs):
    for folder in wall_runs.values():
        st = stages_of(folder)
        for label in ("compress", "equilibrate"):
            if label in st:
                for k in ("sxx", "syy", "szz"):
                    assert st[label][k] == pytest.approx(P0, rel=0.01), (folder.name, label, k)
                assert st[label]["ub"] < 0.01


def test_walls_hold_the_cell_pressure_during_drained_shear(wall_runs):
    """±2 % on every quasi-static row of the shear.

    As in the periodic cell (tests/test_drained.py), a loose 200-sphere sample has sudden
    collapse events (ub > 0.01 for a few hundred steps) faster than any servo; those rows
    are excluded and counted (at most 5 of about 30).
    """
    d = read_history(wall_runs["drained"]).query("stage == 'drained'")
    assert len(d) > 10
    static = d[d.ub < 0.01]
    assert len(d) - len(static) <= 5
    for k in ("sxx_kPa", "syy_kPa"):
        assert np.all(np.abs(static[k] / (P0 / 1e3) - 1) <= 0.02), (k, static[k].min(), static[k].max())
    assert d.q_kPa.iloc[-1] > 50   # the axial walls do load the sample


def test_axial_walls_move_at_the_engineering_strain_rate(wall_runs):
    """eps_a = rate·t.  The rows written during the run show the walls the spheres met in that
    step (the speed set at the end of a step moves the walls for the next, as fix deform does
    with the box), so they lag rate·Δt; the stage's last row, written after the run, does not."""
    d = read_history(wall_runs["drained"]).query("stage == 'drained'")
    dt = json.loads((wall_runs["drained"] / "run.json").read_text())["plan"]["dt_s"]
    t = d.time_s - d.time_s.iloc[0]
    np.testing.assert_allclose(d.eps_a.iloc[1:-1], 0.5 * (t.iloc[1:-1] - dt), rtol=1e-6)
    assert d.eps_a.iloc[-1] == pytest.approx(0.5 * t.iloc[-1], rel=1e-6)
    assert d.eps_a.iloc[-1] == pytest.approx(0.03, rel=1e-4)


def test_constant_volume_between_walls(wall_runs):
    """Undrained and cyclic stages: the lateral walls keep the walls' box volume constant."""
    for kind in ("undrained", "cyclic"):
        d = read_history(wall_runs[kind]).query("stage == @kind")
        assert len(d) > 5
        assert np.abs(d.eps_v).max() < 1e-9, kind
        assert np.abs(d.e - d.e.iloc[0]).max() < 1e-8, kind
    u = read_history(wall_runs["undrained"]).query("stage == 'undrained'")
    # equal_stress: the lateral walls share the volume change so that σxx = σyy
    static = u[u.ub < 0.01].iloc[1:]
    assert np.all(np.abs(static.sxx_kPa - static.syy_kPa) <= 0.03 * static.p_kPa)
    np.testing.assert_allclose(u.du_kPa, u.p_kPa.iloc[0] + u.q_kPa / 3 - u.p_kPa, atol=1e-6)   # Δu = p′0 + q/3 − p′


def test_cyclic_loading_reverses_between_walls(wall_runs):
    """q reaches +40 kPa, the walls reverse; the stage ends on a cycle count or on liquefaction."""
    rev = (wall_runs["cyclic"] / "stage2_reversals.csv").read_text().splitlines()[1:]
    assert len(rev) >= 1
    q = [float(r.split(",")[4]) for r in rev]
    assert q[0] >= 40 and all(qi <= -40 for qi in q[1::2])
    assert json.loads((wall_runs["cyclic"] / "run.json").read_text())["status"] == "complete"


def test_inner_measures_on_every_row(wall_runs):
    h = read_history(wall_runs["drained"])
    assert h.Z_inner.notna().all() and h.e_inner.notna().all()
    c = h[h.stage == "compress"].iloc[-1]
    # the wall effect: the inner box is denser and better connected than the whole sample
    assert c.e_inner < c.e - 0.03
    assert c.Z_inner > c.Z


def test_periodic_inner_measures_equal_the_whole_cell(quick_runs):
    h = read_history(quick_runs["dense"])
    np.testing.assert_array_equal(h.Z_inner, h.Z)
    np.testing.assert_allclose(h.e_inner, h.e, rtol=1e-9)


@pytest.fixture(scope="module")
def compressed_session(tmp_path_factory):
    """A live LAMMPS session after a wall compression, and its plan."""
    from lammps_triax.lammps.driver import LammpsSession
    from lammps_triax.lammps.plan import build_plan
    folder = tmp_path_factory.mktemp("wall_session")
    spec = small_spec("ws", sample=walls_sample(mu_prep=0.2), stages=(fast_compress(),))
    plan = build_plan(spec)
    s = LammpsSession(plan, folder)
    s.setup()
    s.run_stage(plan.stages[0])
    yield s, plan, folder
    s.close()


def _atoms(session):
    lmp = session.lmp
    n = lmp.extract_setting("nlocal")
    x = np.array(lmp.numpy.extract_atom("x")[:n], copy=True)
    r = np.array(lmp.numpy.extract_atom("radius")[:n], copy=True)
    t = np.array(lmp.numpy.extract_atom("type")[:n], copy=True)
    lo = np.array([session.var(f"w{a}lo") for a in "xyz"])
    hi = np.array([session.var(f"w{a}hi") for a in "xyz"])
    return x, r, t, lo, hi


def test_wall_stress_from_the_contact_law_by_hand(compressed_session):
    """σ_ii = (F_lo + F_hi)/2 / face area with F = kn_wall(r) δ, δ = r − distance to the wall (frictionless)."""
    s, plan, _ = compressed_session
    x, r, t, lo, hi = _atoms(s)
    kn = {w.type: w.kn for w in plan.walls.params}
    k = np.array([kn[int(ti)] for ti in t])
    L = hi - lo
    for i, a in enumerate("xyz"):
        f_lo = np.sum(k * np.clip(r - (x[:, i] - lo[i]), 0, None))
        f_hi = np.sum(k * np.clip(r - (hi[i] - x[:, i]), 0, None))
        area = np.prod(np.delete(L, i))
        assert s.var(f"s{a}{a}") == pytest.approx(0.5 * (f_lo + f_hi) / area, rel=1e-6), a
        assert f_lo == pytest.approx(f_hi, rel=0.05)   # at rest: the two walls of a side balance
    assert s.var("V") == pytest.approx(np.prod(L), rel=1e-12)
    assert np.all(x - r[:, None] > lo - 0.05 * r[:, None]) and np.all(x + r[:, None] < hi + 0.05 * r[:, None])


def test_inner_void_ratio_against_the_exact_volume(compressed_session):
    """LAMMPS's e_inner (slab product) against lammps_triax.postprocess.subvolume's exact sphere–box volume."""
    from lammps_triax.postprocess.subvolume import inner_box, void_ratio_in_box
    s, plan, _ = compressed_session
    x, r, t, lo, hi = _atoms(s)
    ilo, ihi = inner_box(lo, hi, plan.walls.inner_cutoff)
    exact = void_ratio_in_box(x, r, ilo, ihi)
    approx = void_ratio_in_box(x, r, ilo, ihi, exact=False)
    assert s.var("e_inner") == pytest.approx(approx, rel=1e-9)
    assert abs(approx - exact) < 0.005   # the documented approximation, small on a real packing
    inside = np.all((x > ilo) & (x < ihi), axis=1)
    assert s.var("Z_inner") == pytest.approx(np.mean(s.lmp.numpy.extract_compute("cn", 1, 1)[inside]), rel=1e-12)
    # the whole sample between the walls: e from the walls' box and the solid volume
    assert s.var("e") == pytest.approx(void_ratio_in_box(x, r, lo, hi), abs=2e-3)


def test_restart_puts_the_walls_back(compressed_session):
    """A restart written by save_stage holds the walls' box; a session reading it finds the same state."""
    from lammps_triax.lammps.driver import LammpsSession
    from lammps_triax.lammps.render import render_save_stage, render_setup
    s, plan, folder = compressed_session
    s.execute(render_save_stage(plan.stages[0], s.ctx))
    before = {k: s.var(k) for k in ("sxx", "syy", "szz", "V", "e", "Z", "wxlo", "wzhi")}
    again = LammpsSession(plan, folder, log_name="log.restart")
    try:
        again.ctx["restart_file"] = "stage1_compress.restart"
        again.execute(render_setup(plan, again.ctx))
        again.execute("run 0 post no")
        for k, v in before.items():
            assert again.var(k) == pytest.approx(v, rel=1e-9, abs=1e-12), k
    finally:
        again.close()
    # the exact inner void ratio of that restart (lammps_triax.postprocess.subvolume, analysis side)
    from lammps_triax.postprocess.subvolume import inner_void_ratio_of_restart
    ex = inner_void_ratio_of_restart(folder / "stage1_compress.restart", plan.walls.inner_cutoff,
                                     plan.walls.restart_margin)
    assert ex["walls_lo"][0] == pytest.approx(before["wxlo"], rel=1e-12)
    assert ex["e"] == pytest.approx(before["e"], rel=1e-9)
    assert ex["e_inner_slab_product"] == pytest.approx(s.var("e_inner"), rel=1e-9)
    assert abs(ex["e_inner"] - s.var("e_inner")) < 0.005


def test_walls_refuse_simple_shear_and_settings_out_of_range():
    spec = small_spec("x", sample=walls_sample(), stages=(fast_compress(), DSS()))
    from lammps_triax.lammps.plan import build_plan
    with pytest.raises(SpecError, match="periodic"):
        build_plan(spec)
    with pytest.raises(SpecError, match="friction"):
        Walls(friction=-1).validate()
    with pytest.raises(SpecError, match="servo_every"):
        Walls(servo_every=0).validate()


def test_wall_plan_logs_gain_and_speed_cap():
    from lammps_triax.model.contact import wall_normal_stiffness
    from lammps_triax.lammps.plan import build_plan
    spec = small_spec("g", sample=walls_sample(gain=30.0, max_velocity=0.02),
                      stages=(fast_compress(), Drained(rate=0.5, eps_a_end=0.01)))
    plan = build_plan(spec)
    for st in plan.stages:
        assert st.params["gain"] == 30.0 and st.params["max_velocity"] == 0.02
    r = plan.classes.radii
    assert plan.walls.params[0].kn == pytest.approx(spec.material.Ec * r[0])   # Ew = Ec: kn = Ec r
    assert wall_normal_stiffness(1.0, 1e30, 2.0) == pytest.approx(4.0)           # rigid wall: 2 Ec r
    from lammps_triax.lammps.render import render_stage_begin
    text = render_stage_begin(plan.stages[1], plan.context())
    assert "30*(" in text and "0.02" in text   # the gain and the cap are in the input
