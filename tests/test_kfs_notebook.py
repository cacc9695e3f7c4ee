"""analysis/kfs_discrepancy.ipynb on its reduced set (150 spheres, 3 % strain, TMD8, TMD23,
TMD10, TMU6): it runs headless against the KFS database and reports the study's numbers."""
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import execute_notebook

ROOT = Path(__file__).resolve().parents[1]
KFSDB = ROOT.parent / "shared" / "kfsdb"
nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytestmark = pytest.mark.skipif(not (KFSDB / "tests.csv").exists(), reason="KFS database not at ../shared/kfsdb")


def test_kfs_discrepancy_notebook_reduced(tmp_path):
    out = tmp_path / "kfs"
    env = {"KFS_DISCREPANCY_MODE": "reduced", "KFS_DISCREPANCY_OUT": str(out)}
    nb = execute_notebook("kfs_discrepancy.ipynb", env, timeout=1800)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors, errors[0]["evalue"] if errors else ""
    summary = json.loads((out / "summary.json").read_text())
    res = json.loads((out / "diagnosis.json").read_text())
    assert set(summary["baseline_errors"]) == {"TMD8", "TMD23", "TMD10", "TMU6"}
    assert all(0 < v < 2 for v in summary["baseline_errors"].values())
    assert res["matching"]["method"] == "relative_density" and res["matching"]["limit_p_kPa"] == 100
    rd = {t["id"]: t["rd"] for t in res["tests"]}
    assert rd["TMD23"] > rd["TMD8"] and [t["role"] for t in res["tests"] if t["id"] == "TMD10"] == ["held-out"]
    mu = {t["id"]: t["mu_prep"] for t in res["tests"]}
    assert mu["TMD23"] < mu["TMD8"]                   # the denser lab test gets the denser DEM sample
    trends = {r["feature"] for r in res["discrepancies"] if r["kind"] == "trend"}
    assert "n_E50" in trends                          # TMD8 (200 kPa) and TMD10 (400 kPa): a stiffness exponent
    assert summary["decision"]
    if summary["cause"] is not None:                  # a named cause comes with its calibration and gain
        g = summary["gain"]                           # the weighted gain with its interval (an older run: a float)
        mean = g["mean"] if isinstance(g, dict) else g
        assert np.isfinite(mean) and set(summary["held_out"]) == {"TMD10", "TMU6"}
        if isinstance(g, dict):
            assert g["lower95"] <= mean <= g["upper95"] and np.isfinite(g["unweighted"])
            assert sum(v["weight"] for v in summary["held_out"].values()) == pytest.approx(1)
        assert (out / "figures" / "gain.png").exists()
    assert (out / "report.md").exists() and (out / "figures" / "overlay_TMU6.png").exists()


def test_full_mode_is_the_readmes_command():
    """The notebook's full mode and the command in analysis/results/kfs_full/README.md are one
    study: the same tests, calibration tests, target tests, candidates, seeds, inertial number,
    re-matching and largest set (a notebook without --rematch was a different study)."""
    import ast
    import shlex
    text = (ROOT / "analysis" / "results" / "kfs_full" / "README.md").read_text().splitlines()
    i = next(k for k, ln in enumerate(text) if ln.strip().startswith("lammps-triax diagnose"))
    cmd = ""
    for ln in text[i:]:
        cmd += ln.strip().rstrip("\\") + " "
        if not ln.rstrip().endswith("\\"):
            break
    argv = shlex.split(cmd)

    def values(flag):
        k = argv.index(flag)
        out = []
        for a in argv[k + 1:]:
            if a.startswith("--"):
                break
            out.append(a)
        return out
    nb = json.loads((ROOT / "analysis" / "kfs_discrepancy.ipynb").read_text())
    src = next("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code" and "MODES = {" in "".join(c["source"]))
    node = next(n for n in ast.parse(src).body if isinstance(n, ast.Assign) and n.targets[0].id == "MODES")
    full = eval(compile(ast.Expression(node.value), "MODES", "eval"), {})["full"]
    assert full["tests"] == values("--tests")
    assert full["calibrate"] == values("--calibrate")
    assert full["mechanisms"] == values("--mechanisms")
    assert full["inertial_number"] == float(values("--inertial-number")[0])
    assert list(full["signature_seeds"]) == [int(s) for s in values("--signature-seeds")]
    assert full.get("rematch", False) == ("--rematch" in argv)
    assert full.get("max_mechanisms", 3) == (int(values("--max-mechanisms")[0]) if "--max-mechanisms" in argv else 3)
    assert full.get("target_tests") == (values("--target-tests") if "--target-tests" in argv else None)
    assert full["program"] == Path(values("--baseline")[0]).name
