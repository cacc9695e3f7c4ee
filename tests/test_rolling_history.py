"""This LAMMPS build negates a contact's rolling spring when the pair changes owner in the
neighbour list; the project avoids owner changes (even atom IDs, nsq lists, no sorting) and
writes restarts only after a 'run 0'.  These tests pin both the trap and the workaround."""
import numpy as np
import pytest

from lammps_triax.lammps.mpi import lammps_module
from lammps_triax.model.contact import pair_params
from lammps_triax.lammps.plan import atom_id

R, DELTA = 0.005, 1e-5


def _pair_across_boundary(t1, t2, z0=0.045):
    pp = pair_params(1, 1, R, R, 200e6, 0.3, 0.5, 0.05, 0.25, 0.03)
    L = lammps_module().lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    L.commands_list(["units si", "atom_style sphere", "atom_modify map array sort 0 0", "boundary p p p",
                     "comm_modify vel yes", "newton on", "region b block 0 0.05 0 0.05 0 0.05", "create_box 1 b"])
    # create two atoms, then give them the wanted IDs through a data file round trip
    import tempfile, os
    d = tempfile.mkdtemp()
    path = os.path.join(d, "two.data")
    with open(path, "w") as f:
        f.write(f"two\n\n2 atoms\n1 atom types\n\n0 0.05 xlo xhi\n0 0.05 ylo yhi\n0 0.05 zlo zhi\n\nAtoms # sphere\n\n"
                f"{t1} 1 {2 * R} 2650 0.02 0.02 {z0}\n{t2} 1 {2 * R} 2650 0.02 0.02 {(z0 + 2 * R - DELTA) % 0.05}\n")
    L.close()
    L = lammps_module().lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    L.commands_list(["units si", "atom_style sphere", "atom_modify map array sort 0 0", "boundary p p p",
                     "comm_modify vel yes", "newton on", f"read_data {path}", "pair_style granular",
                     f"pair_coeff * * hooke {pp.kn} 0 tangential linear_history {pp.kt} 0 0.5 rolling sds "
                     f"{pp.kroll} 0 {pp.muroll} twisting none damping velocity cutoff 0.03",
                     "neighbor 0.001 nsq", "neigh_modify delay 0 every 1 check no", "timestep 1e-7",
                     "thermo_style custom step", "run 0",
                     f"set atom {t1} omega 1 0 0", f"set atom {t2} omega -1 0 0", "run 1000",
                     "set group all omega 0 0 0", "run 10"])
    return L


def _moments(L):
    tags = L.numpy.extract_atom("id")[:2]
    tq = L.numpy.extract_atom("torque")[:2]
    return {int(t): float(tq[k][0]) for k, t in enumerate(tags)}


def _shift_through_boundary(L, t1):
    before = _moments(L)[t1]
    signs = []
    for _ in range(6):  # move the loaded pair once around the periodic cell
        L.command("displace_atoms all move 0 0 0.009 units box")
        L.command("run 10")
        signs.append(np.sign(_moments(L)[t1]) == np.sign(before))
    return before, signs


def test_odd_id_sum_flips_rolling_moment_at_the_boundary():
    """The trap: IDs 1 and 2 (odd sum) – the moment reverses while the pair straddles the boundary."""
    L = _pair_across_boundary(1, 2)
    before, same = _shift_through_boundary(L, 1)
    assert abs(before) > 0
    assert not all(same), "rolling history no longer flips: this LAMMPS build fixed it; the workaround may go"


def test_even_ids_keep_rolling_moment():
    """The workaround: even IDs (as the project writes them) keep the moment through the boundary."""
    t1, t2 = atom_id(1), atom_id(2)
    assert t1 % 2 == 0 and t2 % 2 == 0
    L = _pair_across_boundary(t1, t2)
    before, same = _shift_through_boundary(L, t1)
    assert abs(before) > 0 and all(same)


def test_packing_stays_at_rest_after_compression_and_restart(tmp_path):
    """Conservation check: a compressed packing in a fixed cell keeps its stress (no energy pumped in),
    also after the stage's restart file was written and when it is read back."""
    from conftest import fast_compress, small_spec
    from lammps_triax.lammps.driver import LammpsSession
    from lammps_triax.lammps.plan import build_plan
    plan = build_plan(small_spec(n=300, mu_prep=0.3, stages=(fast_compress(),)))
    S = LammpsSession(plan, tmp_path)
    S.setup()
    S.run_stage(plan.stages[0])
    p0 = S.var("p")
    S.execute("run 5000")
    assert S.var("p") == pytest.approx(p0, rel=0.01)
    # read back the restart into a fresh instance (pair coefficients re-issued by the setup template)
    from lammps_triax.lammps.render import render_setup
    ctx = dict(S.ctx, restart_file="stage1_compress.restart")
    S.close()
    S2 = LammpsSession(plan, tmp_path, log_name="log2.lammps")
    S2.ctx = ctx
    S2.execute(render_setup(plan, ctx))
    S2.execute("run 0")
    assert S2.var("p") == pytest.approx(p0, rel=1e-6)
    S2.execute("run 5000")
    assert S2.var("p") == pytest.approx(p0, rel=0.01)
