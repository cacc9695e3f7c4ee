"""lammps_triax.postprocess: the sample's state recomputed from the dumps, against hand-built
packings (known contacts, forces, rattlers, fabric) and against history.csv of small runs.

Where a dump frame and a history row see the same configuration (the first frame of every
stage; every frame of a wall run, where nothing moves the particles at the end of a step) they
must agree to 1e-6 (stresses) and exactly (Z); the other frames of periodic runs are one
deformation step ahead of their rows (lammps_triax.postprocess.run), which is checked as such:
the axial strain differs by exactly rate·Δt and the stresses by less than the stiffest
possible response to that step (whatever numerics.remap; with the default "affine" the
constant-volume stages in fact agree to 1e-9 on every frame, drained ones to ~5e-6).
"""
import math
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from lammps_triax.postprocess import analyse_run, compare_with_history, history_with_stage_index, open_atoms, open_contacts
from lammps_triax.postprocess import measures as M
from lammps_triax.postprocess.readers import DumpTable, positions
from lammps_triax.model.contact import normal_stiffness

from analysis_runs import EVERY, N, RATE, time_step

# ---------------------------------------------------------------------------------------------
# hand-built packing: a tetrahedron of 4 touching spheres, a fifth touching one of them (1 contact),
# two free spheres; known contacts C = 7, N0 = 2, N1 = 1, so Z = 2·7/7 = 2 and
# Zm = (2·7 − 1)/(7 − 2 − 1) = 13/4.  The tetrahedron's edges are the face diagonals of a cube
# (their normal fabric is I/3), the fifth contact is along z: φ = (2I + e_z e_z)/7.
R, DELTA, DELTA5, KN = 1e-3, 1e-5, 3e-5, 1e6
TILT = (0.01, 0.005, 0.002)
L_BOX = 0.1


def handbuilt_positions() -> np.ndarray:
    s = (2 * R - DELTA) / (2 * math.sqrt(2))
    c = np.array([0.05, 0.05, 0.05])
    tet = c + s * np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    fifth = tet[0] + [0.0, 0.0, 2 * R - DELTA5]
    free = [[0.02, 0.05, 0.05], [0.08, 0.05, 0.05]]
    return np.vstack([tet, fifth, free])


@pytest.fixture(scope="module")
def handbuilt(tmp_path_factory):
    """One frame of dumps (the dumps macro of templates/macros.j2) of the packing in a triclinic cell."""
    from lammps_triax.lammps.mpi import lammps_module
    from lammps_triax.lammps.render import environment
    d = tmp_path_factory.mktemp("handbuilt")
    x = handbuilt_positions()
    lines = ["units si", "atom_style sphere", "atom_modify map array sort 0 0.0", "boundary p p p",
             "comm_modify vel yes", "newton on",
             f"region cell prism 0 {L_BOX} 0 {L_BOX} 0 {L_BOX} {TILT[0]} {TILT[1]} {TILT[2]} units box",
             "create_box 1 cell"]
    lines += [f"create_atoms 1 single {p[0]!r} {p[1]!r} {p[2]!r} units box" for p in x.tolist()]
    lines += [f"set atom * diameter {2 * R!r} density 2650",
              "pair_style granular",
              f"pair_coeff * * hooke {KN} 0.0 tangential linear_history {0.3 * KN} 0.0 0.5 rolling sds 1e3 0.0 0.3 "
              "twisting none damping velocity",
              "neighbor 0.0005 nsq", "timestep 1e-7", "fix nve all nve/sphere"]
    macros = environment().get_template("macros.j2").make_module({"ctx": {"boundary": "periodic"}})
    lines.append(str(macros.dumps(SimpleNamespace(index=1, label="hand"), 1)))
    lines.append("run 0")
    lmp = lammps_module().lammps(cmdargs=["-screen", "none", "-log", "none", "-nocite"])
    import os
    old = os.getcwd()
    os.chdir(d)
    try:
        lmp.commands_string("\n".join(lines))
        volume = lmp.get_thermo("vol")
    finally:
        os.chdir(old)
        lmp.close()
    u = open_atoms(d / "dump.1_hand.atoms.lammpstrj")
    contacts = open_contacts(d / "dump.1_hand.contacts")
    from lammps_triax.postprocess.state import SampleState
    ana = SampleState(u, contacts).run()
    return SimpleNamespace(dir=d, u=u, contacts=contacts, row=ana.results.df.iloc[0], volume=volume, x=x)


def test_handbuilt_contacts_rattlers_and_coordination(handbuilt):
    r = handbuilt.row
    assert (r.C, r.N0, r.N1) == (7, 2, 1)
    assert r.Z == pytest.approx(2.0, abs=1e-15)
    assert r.Zm == pytest.approx(13 / 4, abs=1e-15)
    assert r.Zm >= r.Z


def test_handbuilt_love_weber_stress_and_sign_conventions(handbuilt):
    """Forces and branch vectors from the geometry alone: f = kn δ l/|l| (compression positive)."""
    x = handbuilt.x
    pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3), (0, 4)]
    sig = np.zeros((3, 3))
    for i, j in pairs:
        l = x[i] - x[j]
        f = KN * (2 * R - np.linalg.norm(l)) * l / np.linalg.norm(l)
        sig += np.outer(f, l)
    sig /= L_BOX ** 3
    r = handbuilt.row
    assert handbuilt.volume == pytest.approx(L_BOX ** 3, rel=1e-12)
    assert r.V == pytest.approx(L_BOX ** 3, rel=1e-12)
    for k, c in enumerate(("sxx_kPa", "syy_kPa", "szz_kPa")):
        assert r[c] * 1e3 == pytest.approx(sig[k, k], rel=1e-8), c
    assert r.p_kPa > 0 and r.p_kPa * 1e3 == pytest.approx(np.trace(sig) / 3, rel=1e-8)
    assert r.sxy_kPa * 1e3 == pytest.approx(sig[0, 1], rel=1e-6, abs=1e-9 * abs(sig[0, 0]))
    # the dump's own conventions: fn is the force on id1, b = x(id1) − x(id2)
    row = handbuilt.contacts.frame(0).data.set_index(["id1", "id2"])
    key = (1, 5) if (1, 5) in row.index else (5, 1)
    c = row.loc[key]
    sign = 1 if key == (1, 5) else -1          # id1 = 1: sphere 5 above pushes sphere 1 down
    assert sign * c.fnz == pytest.approx(-KN * DELTA5, rel=1e-6)
    assert sign * c.bz == pytest.approx(-(2 * R - DELTA5), rel=1e-9)


def test_handbuilt_fabric_strong_contacts_and_triclinic_cell(handbuilt):
    r = handbuilt.row
    assert (r.fabric_xx, r.fabric_yy, r.fabric_zz) == pytest.approx((2 / 7, 2 / 7, 3 / 7), abs=1e-9)
    assert r.fabric_az == pytest.approx(1 / 7, abs=1e-9)
    assert r.fabric_ad == pytest.approx(1 / 7, abs=1e-9)
    assert r.strong_fraction == pytest.approx(1 / 7)   # only the fifth contact, 3× the overlap
    cell = handbuilt.u.trajectory[0].data["cell"]
    assert cell.tilt == pytest.approx(TILT, rel=1e-9)
    assert cell.lengths == pytest.approx((L_BOX,) * 3, rel=1e-9)
    assert cell.is_triclinic and cell.volume == pytest.approx(handbuilt.volume, rel=1e-12)
    assert np.allclose(positions(handbuilt.u.trajectory[0]), handbuilt.x, rtol=1e-9, atol=0)   # %.10g, float64


def test_coordination_formulas_on_counts():
    counts = np.array([0, 0, 1, 1, 1, 2, 3, 3, 4, 5])          # N = 10, Σc = 20
    assert M.coordination_number(counts) == 2.0
    assert M.mechanical_coordination_number(counts) == pytest.approx((20 - 3) / (10 - 2 - 3))
    assert M.mechanical_coordination_number(np.zeros(5, int)) == 0.0
    inside = np.array([False] * 5 + [True] * 5)
    assert M.inner_coordination_number(counts, inside) == pytest.approx(17 / 5)


def test_dump_table_reads_one_frame_at_a_time(tmp_path):
    """Index of frames (step, rows, offset), empty frames, lookup by step."""
    head = "ITEM: TIMESTEP\n{s}\nITEM: NUMBER OF ENTRIES\n{n}\nITEM: BOX BOUNDS xy xz yz pp pp pp\n" \
           "-0.1 1.2 0.1\n0 1 0.2\n0 1 0.0\nITEM: ENTRIES a b\n"
    text = head.format(s=0, n=2) + "1 2 \n3 4 \n" + head.format(s=10, n=0) + head.format(s=20, n=1) + "5 6 \n"
    (tmp_path / "d").write_text(text)
    t = DumpTable(tmp_path / "d")
    assert list(t.steps) == [0, 10, 20] and list(t.rows) == [2, 0, 1]
    assert t.at_step(20).data.to_dict("list") == {"a": [5], "b": [6]}
    assert t.at_step(10).data.empty and list(t.at_step(10).data.columns) == ["a", "b"]
    cell = t.cells[0]   # bounds with tilt: xlo = −0.1 − min(0, 0.1, 0.2, 0.3) ...
    assert cell.lo == pytest.approx((-0.1, 0.0, 0.0)) and cell.lengths == pytest.approx((1.0, 1.0, 1.0))
    assert cell.tilt == (0.1, 0.2, 0.0)
    with pytest.raises(KeyError):
        t.at_step(5)


# ---------------------------------------------------------------------------------------------
# cross-check against history.csv

_ANALYSED: dict = {}


def analysed(run) -> pd.DataFrame:
    """analyse_run(run), once per run folder and session."""
    if run not in _ANALYSED:
        _ANALYSED[run] = analyse_run(run)
    return _ANALYSED[run]


def _periodic_check(run, max_rate: float, sheared_start: bool = True) -> pd.DataFrame:
    """Assertions shared by the periodic runs; returns the comparison table."""
    import json
    remap = json.loads((run / "run.json").read_text())["spec"]["numerics"]["remap"]
    m = compare_with_history(analysed(run), history_with_stage_index(run))
    assert len(m) >= 20 and m.same_configuration.sum() >= 3
    stress = ["p_kPa", "q_kPa", "sxx_kPa", "syy_kPa", "szz_kPa"]
    d, dW = [f"d_{c}" for c in stress], [f"dW_{c}" for c in stress]
    m = m[m.C > 0]
    # 1) same configuration: the same contact forces, so the same stress, Z, Zm, e
    same = m[m.same_configuration]
    assert len(same) >= 2
    assert same[d].abs().max().max() <= 1e-6, same[d].abs().max()
    assert (same.C == np.rint(same.Z_hist * N / 2)).all()          # Z exact: the same contacts
    assert np.allclose(same.Zm_dump, same.Zm_hist, rtol=1e-7, atol=0)   # %.8g in history.csv
    assert np.allclose(same.e_dump, same.e_hist, rtol=1e-8, atol=0)
    if sheared_start:   # the second shear stage starts on a sheared state
        assert (same.q_kPa_hist.abs() > 5).any(), "no same-configuration frame in a sheared state"
    # 2) later frames are one deformation step ahead: eps_a by exactly rate·Δt ...
    dt = time_step()
    later = m[~m.same_configuration & m.stage.isin(["drained", "undrained", "cyclic"])]
    assert len(later) >= 10
    assert np.allclose(later.d_eps_a.abs(), RATE * dt, rtol=1e-4, atol=0)
    if remap in ("affine", "v"):
        # ... the cell only: the contacts are the row's, so σV (Σ f ⊗ l) and Z agree on every frame
        assert m[dW].abs().max().max() <= 1e-6, m[dW].abs().max()
        assert (m.C == np.rint(m.Z_hist * N / 2)).all()
        assert np.allclose(m.Zm_dump, m.Zm_hist, rtol=1e-7, atol=0)
    else:
        # ... the particles too: the stresses differ by less than the stiffest response to one step
        # of strain, every contact loaded affinely: |Δσ| ≤ (1 + μ)(1/V) Σ kn |l|² Δε, with
        # Δε ≤ max(rate, servo cap)·Δt per side
        bound = _one_step_bound(run, later, max(RATE, max_rate) * dt)
        dev = later[d].abs().max(axis=1).to_numpy() * later.p_kPa_hist.to_numpy() * 1e3
        assert np.all(dev <= bound), (dev / bound).max()
        assert (later.C - np.rint(later.Z_hist * N / 2)).abs().max() <= 2
    return m


def _one_step_bound(run, rows, d_eps: float) -> np.ndarray:
    import json
    spec = json.loads((run / "run.json").read_text())["spec"]
    Ec, mu = spec["material"]["Ec"], spec["material"]["friction"]
    tables: dict = {}
    out = []
    for _, r in rows.iterrows():
        stem = run / f"dump.{int(r.stage_index)}_{r.stage}"
        if stem not in tables:
            tables[stem] = (DumpTable(f"{stem}.atoms.lammpstrj"), DumpTable(f"{stem}.contacts"))
        atoms = tables[stem][0].at_step(int(r.step)).data.set_index("id")
        c = tables[stem][1].at_step(int(r.step)).data
        kn = normal_stiffness(Ec, atoms.radius.loc[c.id1].to_numpy(), atoms.radius.loc[c.id2].to_numpy())
        l2 = (c[["bx", "by", "bz"]].to_numpy() ** 2).sum(axis=1)
        out.append((1 + mu) * np.sum(kn * l2) * d_eps / r.V)
    return np.asarray(out)


def test_history_stress_is_zero_without_contacts(analysis_runs):
    """The first row of a run (the initial cloud, no contact in the dump) must have zero stress."""
    for kind in ("drained", "walls"):
        m = compare_with_history(analysed(analysis_runs(kind)), history_with_stage_index(analysis_runs(kind)))
        empty = m[m.same_configuration & (m.C == 0)]
        assert len(empty) >= 1
        assert (empty[["p_kPa_hist", "q_kPa_hist", "sxx_kPa_hist", "syy_kPa_hist", "szz_kPa_hist"]] == 0).all().all(), \
            empty[["stage", "step", "p_kPa_hist", "q_kPa_hist"]]


def test_drained_run_matches_history(analysis_runs):
    _periodic_check(analysis_runs("drained"), max_rate=1.0)   # Drained.max_rate: lateral servo cap


def test_undrained_run_matches_history(analysis_runs):
    _periodic_check(analysis_runs("undrained"), max_rate=RATE / 2)


def test_cyclic_run_matches_history(analysis_runs):
    run = analysis_runs("cyclic")
    m = _periodic_check(run, max_rate=RATE / 2, sheared_start=False)
    assert (m.stage == "cyclic").sum() >= 15 and (m.q_kPa_hist < -20).any()   # both load directions


def test_tangential_forces_matter_in_the_exact_check(analysis_runs):
    """Dropping the tangential forces would fail the 1e-6 check on a sheared frame by far."""
    run = analysis_runs("drained")
    m = compare_with_history(analysed(run), history_with_stage_index(run))
    r = m[m.same_configuration & (m.q_kPa_hist.abs() > 5)].iloc[0]
    c = DumpTable(run / f"dump.{int(r.stage_index)}_{r.stage}.contacts").at_step(int(r.step)).data
    sig_n = M.love_weber_stress(c[["fnx", "fny", "fnz"]], c[["bx", "by", "bz"]], r.V)
    q_n = (sig_n[2, 2] - 0.5 * (sig_n[0, 0] + sig_n[1, 1])) / 1e3
    assert abs(q_n - r.q_kPa_hist) > 1e-3 * r.p_kPa_hist
    assert abs(np.trace(sig_n) / 3e3 - r.p_kPa_hist) <= 1e-6 * r.p_kPa_hist   # f_t ⊥ l: no part in p′


def test_walls_run_matches_history_on_every_frame(analysis_runs):
    """Walls do not remap the particles: every frame is the configuration of its row.

    history.csv's stresses are the walls' (F_lo − F_hi)/(2A); the Love–Weber stress over the
    walls' box differs from them by the particles' unbalanced forces only (frictionless walls):
    σ_kk = σ_kk,wall + (1/V) Σ_p F_p,k (x_p,k − x̄_k), F_p the sum of the contact forces on p.
    """
    from lammps_triax.postprocess.walls import wall_contacts
    from lammps_triax.postprocess.subvolume import inner_box, slab_product_volume
    run = analysis_runs("walls")
    m = compare_with_history(analysed(run), history_with_stage_index(run))
    assert len(m) >= 100 and (m[m.stage == "drained"].C_wall > 0).all()
    loaded = m[m.p_kPa_hist > 1.0]
    stress = ["d_p_kPa", "d_q_kPa", "d_sxx_kPa", "d_syy_kPa", "d_szz_kPa"]
    assert loaded[stress].abs().max().max() <= 1e-6
    assert (m.C == np.rint(m.Z_hist * N / 2)).all()
    assert np.allclose(m.Zm_dump, m.Zm_hist, rtol=1e-7, atol=0)   # %.8g in history.csv
    some = m.n_inner > 0          # none inside: Z_inner undefined (NaN here, 0 in history.csv)
    assert some.sum() > 50 and (m.Z_inner_hist[~some] == 0).all()
    assert np.allclose(m.Z_inner_dump[some], m.Z_inner_hist[some], rtol=1e-7, atol=0)   # %.8g in history.csv
    assert np.allclose(m.e_dump, m.e_hist, rtol=1e-8, atol=0)
    assert np.allclose(m.eps_a_dump, m.eps_a_hist, rtol=0, atol=1e-9)
    assert np.allclose(m.eps_v_dump, m.eps_v_hist, rtol=0, atol=1e-9)
    # the Love–Weber stress over the walls' box and the unbalanced-force identity, on the last frame
    r = m.iloc[-1]
    stem = run / f"dump.{int(r.stage_index)}_{r.stage}"
    walls = wall_contacts(stem)
    atoms = DumpTable(f"{stem}.atoms.lammpstrj").at_step(int(r.step)).data.set_index("id")
    c = DumpTable(f"{stem}.contacts").at_step(int(r.step)).data
    f = c[["fnx", "fny", "fnz"]].to_numpy() + c[["ftx", "fty", "ftz"]].to_numpy()
    F = np.zeros((len(atoms), 3))
    np.add.at(F, atoms.index.get_indexer(c.id1), f)
    np.add.at(F, atoms.index.get_indexer(c.id2), -f)
    w = walls.table.at_step(int(r.step)).data.set_index("id")
    for k, ax in enumerate("xyz"):
        np.add.at(F[:, k], atoms.index.get_indexer(w.index),
                  sum(w[f"f{ax}_{side}"].to_numpy() for side in ("xlo", "xhi", "ylo", "yhi", "zlo", "zhi")))
    cell = walls.cell(int(r.step))
    centre = np.asarray(cell.lo) + 0.5 * np.asarray(cell.lengths)
    x = atoms[["x", "y", "z"]].to_numpy()
    for k, ax in enumerate("xyz"):
        extra = np.sum(F[:, k] * (x[:, k] - centre[k])) / cell.volume / 1e3
        assert r[f"s{ax}{ax}_kPa_lw"] == pytest.approx(r[f"s{ax}{ax}_kPa_dump"] + extra, rel=1e-6)
    # e_inner of history.csv is the templates' slab-product approximation in the same inner box
    rec = __import__("json").loads((run / "run.json").read_text())
    cutoff = rec["spec"]["sample"]["walls"]["inner_cutoff"] * rec["plan"]["d50_dem_m"]
    lo, hi = inner_box(cell.lo, np.asarray(cell.lo) + np.asarray(cell.lengths), cutoff)
    vs = slab_product_volume(x, atoms.radius.to_numpy(), lo, hi).sum()
    h = history_with_stage_index(run).set_index(["stage_index", "step"]).loc[(int(r.stage_index), int(r.step))]
    assert np.prod(hi - lo) / vs - 1 == pytest.approx(h.e_inner, rel=1e-7)


def test_zm_at_least_z_on_every_frame(analysis_runs):
    for kind in ("drained", "walls"):
        a = analysed(analysis_runs(kind))
        jammed = a[a.Z >= 1]                 # Zm = (2C − N1)/(N − N0 − N1) ≥ Z once Z ≥ 1
        assert len(jammed) > 10 and (jammed.Zm >= jammed.Z - 1e-12).all()
        assert a.Zm.ge(0).all() and (a.N0 + a.N1 <= N).all()


def test_inner_box_void_ratio_of_a_periodic_sample(analysis_runs):
    """An inner box two diameters in from the faces of a periodic cell: the same packing, so
    e_inner is close to e; a margin below the largest radius is refused (images would reach in)."""
    run = analysis_runs("drained")
    from lammps_triax.postprocess.run import analyse_stage, stage_dumps
    sd = [s for s in stage_dumps(run) if s.label == "drained"][0]
    r0 = np.asarray(DumpTable(sd.atoms).frame(0).data.radius)
    a = analyse_stage(sd, margin=float(4 * r0.mean()))
    assert (a.n_inner > 5).all() and (a.n_inner < N).all()
    assert np.allclose(a.e_inner, a.e, rtol=0.15)
    assert (a.Z_inner > 0).all()
    with pytest.raises(ValueError):
        analyse_stage(sd, margin=float(0.5 * r0.min()))    # images would reach in


def test_memory_stays_flat_with_many_frames(tmp_path):
    """Analysing 8× more frames of a (synthetic) dump allocates no more at its peak than a few
    frames' worth plus one result row per frame; the files themselves are 8× larger
    (analysis/memory_flat.py measures the process's peak RSS on a real run)."""
    import tracemalloc
    from lammps_triax.postprocess.state import SampleState
    rng = np.random.default_rng(0)
    n, c, L = 100, 300, 0.05
    x = rng.uniform(0, L, (n, 3)).tolist()
    atoms_head = ("ITEM: TIMESTEP\n{s}\nITEM: NUMBER OF ATOMS\n%d\nITEM: BOX BOUNDS pp pp pp\n0 %r\n0 %r\n0 %r\n"
                  "ITEM: ATOMS id type radius x y z vx vy vz omegax omegay omegaz fx fy fz\n") % (n, L, L, L)
    cont_head = ("ITEM: TIMESTEP\n{s}\nITEM: NUMBER OF ENTRIES\n%d\nITEM: BOX BOUNDS pp pp pp\n0 %r\n0 %r\n0 %r\n"
                 "ITEM: ENTRIES id1 id2 fnx fny fnz ftx fty ftz frx fry frz bx by bz\n") % (c, L, L, L)
    arows = "".join(f"{2 * (i + 1)} 1 0.003 {x[i][0]!r} {x[i][1]!r} {x[i][2]!r} 0 0 0 0 0 0 0 0 0\n" for i in range(n))
    ids = (2 * (rng.integers(0, n, (c, 2)) + 1)).tolist()
    vals = rng.normal(size=(c, 12)).tolist()
    crows = "".join(f"{i} {j} " + " ".join(f"{v:.6g}" for v in row) + "\n" for (i, j), row in zip(ids, vals))

    def peak(frames: int) -> int:
        d = tmp_path / str(frames)
        d.mkdir()
        with open(d / "a", "w") as fa, open(d / "c", "w") as fc:
            for k in range(frames):
                fa.write(atoms_head.format(s=k) + arows)
                fc.write(cont_head.format(s=k) + crows)
        u = open_atoms(d / "a")
        t = open_contacts(d / "c")
        tracemalloc.start()
        SampleState(u, t).run()
        out = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        u.trajectory.close()
        return out

    small, large = peak(5), peak(40)
    frame_bytes = len(arows) + len(crows)
    # each extra frame may add its result row (~2 kB), not the frame (~50 kB of text)
    assert (large - small) / 35 < 0.1 * frame_bytes, (small, large, frame_bytes)
