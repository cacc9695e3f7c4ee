"""A sample from an existing packing file (sample.packing): the CSV and LAMMPS-data layouts, their
errors (one line, exit 2), a run from the exported cloud equal to the run from the cloud itself, and a
packing prepared in YADE sheared in LAMMPS and YADE (the cross-check's comparison table)."""
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import fast_compress, small_spec
from lammps_triax.cli import main
from lammps_triax.lammps.plan import build_plan, cloud_data_text
from lammps_triax.model.packing import read_packing, write_packing_csv
from lammps_triax.model.specs import Drained, Equilibrate, Output, RunSpec, Sample
from lammps_triax.model.validation import SpecError

needs_yade = pytest.mark.skipif(shutil.which("yade") is None, reason="yade executable not found")
N = 150


def cloud_plan(boundary="periodic"):
    return build_plan(small_spec("c", n=N, sample=Sample(n=N, mu_prep=0.3, boundary=boundary)))


def body(text: str) -> str:
    return text.split("\n", 1)[1]     # all but the title line


@pytest.mark.parametrize("boundary", ["periodic", "walls"])
def test_exported_cloud_gives_the_same_data_file(tmp_path, boundary):
    plan = cloud_plan(boundary)
    ref = cloud_data_text(plan)
    (tmp_path / "c.data").write_text(ref)
    write_packing_csv(tmp_path / "c.csv", plan.positions, plan.classes.per_particle_diameters() / 2, [plan.side] * 3)
    for f in ("c.data", "c.csv"):
        spec = RunSpec(name="p", sample=Sample(packing=str(tmp_path / f), mu_prep=0.3, boundary=boundary))
        assert spec.sample.n == N                      # taken from the file
        p = build_plan(spec)
        assert body(cloud_data_text(p)) == body(ref)
        assert p.packing.void_ratio() == pytest.approx(plan.side ** 3 / plan.classes.solid_volume() - 1, rel=1e-12)
        assert spec.to_dict()["sample"]["packing"] == str(tmp_path / f)
    # without the key nothing in a spec's record changes
    assert "packing" not in small_spec("x").to_dict()["sample"]


def test_csv_box_side_file_offset_box_and_classes(tmp_path):
    rng = np.random.default_rng(3)
    x = rng.random((60, 3)) * 0.04 + [1.0, 2.0, 3.0]
    r = np.where(np.arange(60) % 3 == 0, 0.004, 0.003)
    (tmp_path / "p.csv").write_text("radius,x,y,z\n" + "\n".join(",".join(repr(float(v)) for v in (ri, a, b, c)) for (a, b, c), ri in zip(x, r)))
    (tmp_path / "p.csv.box").write_text("1.0 1.04 2.0 2.04 3.0 3.04\n")
    pk = read_packing(tmp_path / "p.csv", periodic=False)
    assert pk.n == 60 and np.allclose(pk.L, 0.04) and pk.x.min() >= 0 and pk.x.max() <= 0.04
    assert list(pk.classes.diameters) == [0.006, 0.008] and list(pk.classes.counts) == [40, 20]
    assert (pk.diameters[np.arange(60) % 3 == 0] == 0.008).all()


@pytest.mark.parametrize("text, extra, message", [
    ("x,y,z,radius\n0.1,0.1,0.1,0.01\n0.2,0.2,0.2,0.01\n", None, "no box"),
    ("# box: 0 1 0 1\nx,y,z,radius\n0.1,0.1,0.1,0.01\n0.2,0.2,0.2,0.01\n", None, "needs 6 numbers"),
    ("# box: 0 1 0 1 0 1\nx,y,r\n0.1,0.1,0.01\n", None, "x,y,z,radius"),
    ("# box: 0 1 0 1 0 1\nx,y,z,radius\n0.1,0.1,0.1,-0.01\n0.2,0.2,0.2,0.01\n", None, "radius positive"),
    ("# box: 0 1 0 1 0 1\nx,y,z,radius\n0.1,0.1,1.5,0.01\n0.2,0.2,0.2,0.01\n", "walls", "outside the walls"),
    ("# box: 0 1 0 1 0 1\nx,y,z,radius,type\n0.1,0.1,0.1,0.01,1\n0.2,0.2,0.2,0.02,1\n", None, "type column"),
])
def test_bad_packing_is_one_line_before_anything_runs(tmp_path, capsys, text, extra, message):
    (tmp_path / "p.csv").write_text(text)
    prog = tmp_path / "prog.toml"
    prog.write_text(f'name = "bad"\n[sample]\npacking = "{tmp_path / "p.csv"}"\n'
                    + (f'boundary = "{extra}"\n' if extra else "") + '[[stages]]\nkind = "compress"\n')
    assert main(["show", str(prog)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lammps-triax: error: sample.packing") and message in err[0], err


def test_packing_rules(tmp_path):
    plan = cloud_plan()
    (tmp_path / "c.data").write_text(cloud_data_text(plan))
    f = str(tmp_path / "c.data")
    with pytest.raises(SpecError, match=r"sample.n = 300, but sample.packing holds 150"):
        Sample(packing=f, n=300).validate()
    with pytest.raises(SpecError, match="target_e0/target_rd"):
        Sample(packing=f, target_rd=0.5).validate()
    with pytest.raises(SpecError, match="no such file"):
        Sample(packing=str(tmp_path / "none.csv")).validate()


def test_run_from_exported_cloud_is_the_run_from_the_cloud(tmp_path):
    """The cloud written as a CSV packing and run from it: the same history, bit for bit."""
    from lammps_triax.runs.runner import run_spec
    ref = small_spec("ref", n=N, stages=(fast_compress(),), output=Output(history_every=500))
    plan = build_plan(ref)
    csv = write_packing_csv(tmp_path / "cloud.csv", plan.positions, plan.classes.per_particle_diameters() / 2,
                            [plan.side] * 3)
    from_file = ref.replace(name="ref", sample=Sample(packing=str(csv), mu_prep=0.3))
    run_spec(ref, tmp_path / "a", progress=False)
    rec = run_spec(from_file, tmp_path / "b", progress=False)
    assert (tmp_path / "a" / "history.csv").read_text() == (tmp_path / "b" / "history.csv").read_text()
    assert rec["plan"]["packing"]["e"] == pytest.approx(plan.side ** 3 / plan.classes.solid_volume() - 1)


@needs_yade
@pytest.mark.yade
def test_yade_prepared_packing_sheared_in_both_codes(tmp_path):
    """YADE compresses the cloud and exports it; LAMMPS reads it (contact history zero), re-settles it and
    both codes shear that state: the comparison table of yade-check, within its tolerances."""
    from lammps_triax.yade import harness
    from lammps_triax.yade.packing_check import with_yade_packing
    spec = small_spec("yp", n=N, stages=(fast_compress(), Equilibrate(), Drained(rate=0.5, eps_a_end=0.004)),
                      output=Output(history_every=500))
    spec = with_yade_packing(spec, tmp_path / "yade_packing")
    pk = read_packing(spec.sample.packing)
    hist = pd.read_csv(tmp_path / "yade_packing" / "history.csv")
    assert pk.n == N and hist.p_kPa.iloc[-1] == pytest.approx(200, rel=0.02)    # YADE's own compression
    assert pk.void_ratio() == pytest.approx(hist.e.iloc[-1], rel=1e-4)        # the file is YADE's last state
    res = harness.check_run(spec, tmp_path / "check")
    _, md, _ = harness.compare_results(res, tmp_path)
    tab = pd.read_csv(tmp_path / "comparison.csv").set_index("figure")
    assert tab.loc["Z0", "ok_affine"] and tab.loc["E_sec_MPa", "ok_affine"], md.read_text()
    prep = pd.read_csv(tmp_path / "check" / "prep" / "history.csv", comment="#")
    assert prep.e.iloc[0] == pytest.approx(pk.void_ratio(), rel=1e-6)         # LAMMPS started from the file
