"""lammps-triax report and analysis/thesis_reproduction.ipynb on the committed full-size thesis results
(analysis/results/thesis/runs: run.json, history.csv, cycles.csv of the thesis programs; no simulation):
the study's figures, claims.md with numbers that an independent reading of the files gives again, and
bad input (no run.json; a failed run) as one line / marked incomplete."""
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import execute_notebook
from lammps_triax.cli import main

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "analysis" / "results" / "thesis"
RUNS = RESULTS / "runs"
KFSDB = ROOT.parent / "shared" / "kfsdb"
pytestmark = [pytest.mark.skipif(not (RUNS / "thesis_drained_walls").is_dir(), reason="no committed thesis results"),
              pytest.mark.skipif(not (KFSDB / "tests.csv").exists(), reason="KFS database not at ../shared/kfsdb")]


def claim_rows(md: str) -> list[list[str]]:
    rows = [ln for ln in md.split("## DEM limits")[0].splitlines() if ln.startswith("| ") and not ln.startswith("| fig.")]
    return [[c.strip() for c in ln.strip("|").split(" | ")] for ln in rows]


def test_notebook_reduced_draws_every_study_figure(tmp_path):
    pytest.importorskip("nbclient")
    out = tmp_path / "thesis"
    nb = execute_notebook("thesis_reproduction.ipynb", {"THESIS_REPORT_MODE": "reduced", "THESIS_REPORT_OUT": out},
                          timeout=600)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors, errors[0]["evalue"] if errors else ""
    drawn = sorted(p.name for p in out.glob("fig4_*.png"))
    committed = sorted(p.name for p in RESULTS.glob("fig4_*.png"))
    assert drawn == committed and len(drawn) >= 3
    assert all((out / n).stat().st_size > 20_000 for n in drawn)
    md = (out / "claims.md").read_text()
    assert md == (RESULTS / "claims.md").read_text()         # the committed table is what the code gives
    rows = claim_rows(md)
    assert len(rows) == 18
    assert all(r[5].startswith(("agrees", "differs", "not testable")) for r in rows)


def test_claim_numbers_from_the_raw_files():
    """ε_v at 10 % of the drained walls runs and their lab tests, read straight from history.csv and the KFS CSV."""
    from lammps_triax.report import claims
    from lammps_triax.report.runs import RunSet
    runs = RunSet.read([RUNS])
    c = claims.drained_volume(runs, claims.LabCurves())
    if c.verdict.startswith("not testable"):
        pytest.skip("drained walls runs not complete in the committed results")
    for name, lab in (("TMD8_RD055", "TMD8"), ("TMD13_RD062", "TMD13"), ("TMD23_RD094", "TMD23")):
        h = pd.read_csv(RUNS / "thesis_drained_walls" / name / "history.csv", comment="#")
        h = h[h.stage == "drained"]
        ev = 100 * np.interp(0.10, h.eps_a, h.eps_v)
        lc = pd.read_csv(KFSDB / "TMD" / f"{lab}.csv")
        lev = np.interp(10.0, lc.eps1_pct, lc.epsv_pct)
        ours = c.ours.split(f"{name}: ")[1].split(";")[0].split(" / ")
        theirs = c.lab.split(f"{lab}: ")[1].split(";")[0].split(" / ")
        assert float(ours[1]) == pytest.approx(ev, abs=0.006) and float(theirs[1]) == pytest.approx(lev, abs=0.006)


def test_bad_input_is_one_line_and_failed_runs_are_marked(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lammps-triax: error:") and "no run.json" in err[0]
    src = next(p.parent for p in sorted(RUNS.glob("thesis_cyclic_walls/*/run.json")))
    dst = tmp_path / "runs" / "thesis_cyclic_walls" / src.name
    shutil.copytree(src, dst)
    rec = json.loads((dst / "run.json").read_text())
    rec.update(status="failed", reason="stage 3 (cyclic): SIGTERM")
    (dst / "run.json").write_text(json.dumps(rec))
    assert main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert f"thesis_cyclic_walls/{src.name} is failed (stage 3 (cyclic): SIGTERM)" in err
    md = (tmp_path / "o" / "claims.md").read_text()
    assert f"thesis_cyclic_walls/{src.name} | failed: stage 3 (cyclic): SIGTERM |" in md
    from lammps_triax.report.runs import read_run
    assert "[FAILED: stage 3 (cyclic): SIGTERM]" in read_run(dst).label()
    (dst / "history.csv").unlink()
    assert main(["report", str(dst), "--out", str(tmp_path / "o")]) == 2
    assert "no history.csv" in capsys.readouterr().err
