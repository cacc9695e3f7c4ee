"""HPC export: decks rendered from the same templates reproduce the Python-driven run."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lammps_triax.runs.export import collect, export_program, run_deck
from lammps_triax.workflows.batch import run_program
from conftest import with_fast_compress

HERE = Path(__file__).resolve().parent
SMALL = with_fast_compress("""
name = "small"
[sample]
n = 200
mu_prep = 0.3
[output]
history_every = 500
[[stages]]
kind = "compress"
[[stages]]
kind = "equilibrate"
[[stages]]
kind = "drained"
rate = 0.5
eps_a_end = 0.05
""")


def test_golden_deck_unchanged(tmp_path):
    """The rendered deck changes only when the templates change (then: python3 tests/golden/update.py, review the diff)."""
    sys.path.insert(0, str(HERE / "golden"))
    from update import render
    text = render(HERE / "golden" / "small_drained.toml", tmp_path)
    golden = (HERE / "golden" / "small_drained.in.lmp").read_text()
    assert text == golden, "deck differs from tests/golden/small_drained.in.lmp: review and run tests/golden/update.py"


@pytest.fixture(scope="module")
def deck_and_python(tmp_path_factory):
    base = tmp_path_factory.mktemp("export")
    prog = base / "small.toml"
    prog.write_text(SMALL)
    export_program(prog, base / "deck")
    deck = base / "deck" / "small" / "small"
    res = run_deck(deck)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert run_program(prog, base / "py", progress=False) == 0
    return deck, base / "py" / "small" / "small"


def _at(h, strains):
    d = h[h.stage == "drained"]
    return {k: np.interp(strains, d.eps_a, d[k]) for k in ("p_kPa", "q_kPa", "eps_v")}


def test_deck_reproduces_python_run(deck_and_python):
    deck, py = deck_and_python
    a = pd.read_csv(deck / "history.csv", comment="#")
    b = pd.read_csv(py / "history.csv", comment="#")
    fa, fb = _at(a, [0.01, 0.02, 0.05]), _at(b, [0.01, 0.02, 0.05])
    for k in fa:
        np.testing.assert_allclose(fa[k], fb[k], rtol=0.01, err_msg=k)
    # in fact the two paths execute the same commands: the histories agree to the printed digits
    assert a.shape == b.shape
    num = a.select_dtypes("number").columns
    assert float((a[num] - b[num]).abs().max().max()) == 0.0


def test_collect_makes_a_run_folder(deck_and_python):
    deck, py = deck_and_python
    (path,) = collect(deck)
    rec = json.loads(path.read_text())
    ref = json.loads((py / "run.json").read_text())
    assert rec["status"] == "complete"
    assert [s["label"] for s in rec["stages"]] == [s["label"] for s in ref["stages"]]
    for s, r in zip(rec["stages"], ref["stages"]):
        assert s["end_step"] == r["end_step"]
        assert s["p"] == pytest.approx(r["p"], rel=1e-12)
    assert rec["summary"]["drained"]["q_peak_kPa"] == pytest.approx(ref["summary"]["drained"]["q_peak_kPa"])
    from lammps_triax.report.plots import plot_run
    assert plot_run(deck)  # the analysis side reads the deck's folder like a Python run


def test_failing_deck_is_collected_as_failed(tmp_path):
    prog = tmp_path / "p.toml"
    prog.write_text(SMALL.replace('kind = "compress"', 'kind = "compress"\nmax_steps = 2000'))
    export_program(prog, tmp_path / "deck")
    deck = tmp_path / "deck" / "small" / "small"
    res = run_deck(deck)
    assert res.returncode != 0
    (path,) = collect(deck)
    rec = json.loads(path.read_text())
    assert rec["status"] == "failed" and "did not reach its end criterion" in rec["reason"]


def test_mpi_two_ranks_deck_equals_python_driver(tmp_path):
    """`mpirun -np 2 lmp -in in.lmp` and `mpirun -np 2 python -m lammps_triax run` execute the same
    commands on the same decomposition: identical histories; run.json records 2 ranks."""
    from lammps_triax.lammps.mpi import mpi_env, mpirun_executable
    prog = tmp_path / "small.toml"
    # what is compared is the executed commands, not the physics: a smaller, less settled sample
    # and a short shear keep this 2-rank test quick (at 200 spheres it took over two minutes)
    prog.write_text(SMALL.replace("n = 200", "n = 150").replace("eps_a_end = 0.05", "eps_a_end = 0.01")
                    .replace('kind = "compress"', 'kind = "compress"\ntol = 0.05\nunbalanced = 0.05')
                    .replace('kind = "equilibrate"', 'kind = "equilibrate"\ntol = 0.05\nunbalanced = 0.05'))
    export_program(prog, tmp_path / "deck")
    deck = tmp_path / "deck" / "small" / "small"
    assert run_deck(deck, np=2).returncode == 0
    res = subprocess.run([mpirun_executable(), "-np", "2", sys.executable, "-m", "lammps_triax", "run", str(prog),
                          "--out", str(tmp_path / "py"), "--quiet"], env=mpi_env(), capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.count("runs complete") == 1  # only rank 0 reports
    py = tmp_path / "py" / "small" / "small"
    a = pd.read_csv(deck / "history.csv", comment="#")
    b = pd.read_csv(py / "history.csv", comment="#")
    num = a.select_dtypes("number").columns
    assert a.shape == b.shape and float((a[num] - b[num]).abs().max().max()) == 0.0
    assert json.loads((py / "run.json").read_text())["mpi_ranks"] == 2


def test_serial_preparation_split_reproduces_the_whole_deck(deck_and_python, tmp_path):
    """`export --prepare-serial`: prep.lmp (compress, equilibrate) then shear.lmp (from the
    preparation's restart) give the history of the one-piece deck, bit for bit, and collect reads
    both logs as one run."""
    from lammps_triax.runs.export import PREP_DECK, SHEAR_DECK, SHEAR_LOG
    whole, _ = deck_and_python
    prog = tmp_path / "small.toml"
    prog.write_text(SMALL)
    export_program(prog, tmp_path / "split", prepare_serial=True)
    deck = tmp_path / "split" / "small" / "small"
    assert "prep.lmp" in (tmp_path / "split" / "small" / "jobs.txt").read_text()
    res = run_deck(deck, deck=PREP_DECK)
    assert res.returncode == 0, res.stdout[-2000:]
    assert "STAGE_DONE 3" not in (deck / "log.lammps").read_text()     # the preparation deck stops after stage 2
    res = run_deck(deck, deck=SHEAR_DECK, log=SHEAR_LOG)
    assert res.returncode == 0, res.stdout[-2000:]
    a = pd.read_csv(deck / "history.csv", comment="#")
    b = pd.read_csv(whole / "history.csv", comment="#")
    num = a.select_dtypes("number").columns
    assert a.shape == b.shape and float((a[num] - b[num]).abs().max().max()) == 0.0
    (path,) = collect(deck)
    rec = json.loads(path.read_text())
    assert rec["status"] == "complete" and [s["index"] for s in rec["stages"]] == [1, 2, 3]


def test_prepare_serial_needs_a_shear_stage(tmp_path):
    from lammps_triax.runs.export import export_run
    from lammps_triax.model.program import program_from_dict
    spec = program_from_dict({"name": "p", "sample": {"n": 200}, "stages": [{"kind": "compress"}]}).runs[0]
    with pytest.raises(ValueError, match="preparation stages followed by a shear stage"):
        export_run(spec, tmp_path / "d", prepare_serial=True)
