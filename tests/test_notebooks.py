"""The notebooks in analysis/ run headless (nbclient) against small runs made here, and the
figures of a run (lammps_triax.report.plots) come out for drained and cyclic runs."""
from pathlib import Path

import numpy as np
import pytest

from conftest import execute_notebook

ROOT = Path(__file__).resolve().parents[1]
nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")


def execute(name: str, env: dict):
    return execute_notebook(name, env)


def outputs(nb, kind):
    return [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == kind]


def test_run_figures_notebook(analysis_runs):
    run = analysis_runs("drained")
    nb = execute("run_figures.ipynb", {"LAMMPS_TRIAX_RUN": run, "LAMMPS_TRIAX_LAB": ""})
    assert not outputs(nb, "error")
    for name in ("q_eps_a.png", "eps_v_eps_a.png", "q_p.png", "Z_eps_a.png", "Z_p.png", "e_logp.png"):
        assert (run / "figures" / name).stat().st_size > 10_000, name
    shown = [o for o in outputs(nb, "display_data") + outputs(nb, "execute_result") if "image/png" in o.get("data", {})]
    assert len(shown) >= 7     # six history figures and the dumps panel


def test_cyclic_walkthrough_notebook(analysis_runs):
    run = analysis_runs("cyclic")
    nb = execute("cyclic_walkthrough.ipynb", {"LAMMPS_TRIAX_CYCLIC_RUN": run})
    assert not outputs(nb, "error")
    text = "".join(o.text for o in outputs(nb, "stream"))
    assert "1 cyclic stage(s)" in text and "reversals at steps [" in text
    shown = [o for o in outputs(nb, "display_data") if "image/png" in o.get("data", {})]
    assert len(shown) == 2     # the cycle-by-cycle panels and the dumps panel


def test_plot_run_with_lab_overlay_and_cycle_figures(analysis_runs, tmp_path):
    from lammps_triax.report.plots import cycle_number, plot_run
    kfs = ROOT.parent / "shared" / "kfsdb"
    lab = "TMD8" if (kfs / "tests.csv").exists() else None
    names = {p.name for p in plot_run(analysis_runs("drained"), lab=lab, out=tmp_path / "d", dumps=True)}
    assert {"q_eps_a.png", "eps_v_eps_a.png", "q_p.png", "Z_eps_a.png", "Z_p.png", "e_logp.png",
            "fabric_eps_a.png"} <= names
    names = {p.name for p in plot_run(analysis_runs("cyclic"), out=tmp_path / "c")}
    assert {"ru_N.png", "eps_a_N.png"} <= names
    # N = ½ at the first reversal, 1 at the second; before any reversal at the pace of the stage
    n = cycle_number([100, 150, 200, 300, 350], 100, [200, 300])
    assert np.allclose(n, [0.0, 0.25, 0.5, 1.0, 1.25])
    assert np.allclose(cycle_number([0, 50], 0, []), [0.0, 0.5])
