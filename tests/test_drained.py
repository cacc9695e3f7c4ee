"""Core physics on small periodic samples: isotropic compression, drained shear, outputs."""
import json

import numpy as np
import pytest

from lammps_triax.postprocess.history import read_history
from lammps_triax.model.invariants import deviator_stress, mean_stress
from lammps_triax.lammps.plan import HISTORY_COLUMNS
from conftest import tiny_program


def test_isotropic_stage_ends_within_one_percent(quick_runs):
    for folder in quick_runs.values():
        rec = json.loads((folder / "run.json").read_text())
        assert rec["status"] == "complete"
        for st in rec["stages"][:2]:  # compress and equilibrate
            for k in ("sxx", "syy", "szz"):
                assert st[k] == pytest.approx(200e3, rel=0.01), (folder.name, st["label"], k)
            assert st["ub"] < 0.01


def test_drained_holds_lateral_stress_on_every_row(quick_runs):
    """±2 % on every row of the dense sample; on the loose one on every quasi-static row.

    A loose sample near isostaticity (Z ≈ 3) has sudden collapse events: for a few hundred
    steps every stress drops together and the unbalanced force jumps above 0.01, faster than
    any servo on the cell can follow. Those rows (at most 3) are excluded and counted.
    """
    for folder in quick_runs.values():
        h = read_history(folder)
        d = h[h.stage == "drained"]
        assert len(d) > 20
        static = d[d.ub < 0.01] if folder.name == "loose" else d
        assert len(d) - len(static) <= 3, (folder.name, len(d) - len(static))
        for k in ("sxx_kPa", "syy_kPa"):
            assert np.all(np.abs(static[k] / 200.0 - 1) <= 0.02), (folder.name, k, static[k].min(), static[k].max())


def test_q_rises_then_levels_off(quick_runs):
    for folder in quick_runs.values():
        d = read_history(folder).query("stage == 'drained'")
        q, ea = d.q_kPa.to_numpy(), d.eps_a.to_numpy()
        assert q[-1] > 0
        n = len(q)
        k0 = max(3, n // 10)
        initial = (q[k0] - q[0]) / (ea[k0] - ea[0])
        final = (q[-1] - q[-n // 3]) / (ea[-1] - ea[-n // 3])
        # dense samples are near their peak by 5 %, loose ones still harden, more slowly
        assert initial > (5 if folder.name == "dense" else 2) * abs(final), (folder.name, initial, final)


def test_loose_contracts_dense_dilates(quick_runs):
    loose = read_history(quick_runs["loose"]).query("stage == 'drained'")
    dense = read_history(quick_runs["dense"]).query("stage == 'drained'")
    assert loose.eps_v.iloc[-1] > 0.002   # contraction
    assert dense.eps_v.iloc[-1] < -0.002  # dilation
    e_loose = loose.e.iloc[0]
    e_dense = dense.e.iloc[0]
    assert e_dense < e_loose


def test_history_schema_and_consistency(quick_runs):
    h = read_history(quick_runs["dense"])
    assert tuple(h.columns) == HISTORY_COLUMNS
    assert list(dict.fromkeys(h.stage)) == ["compress", "equilibrate", "drained"]
    assert h.step.is_monotonic_increasing
    np.testing.assert_allclose(h.p_kPa, mean_stress(h.sxx_kPa, h.syy_kPa, h.szz_kPa), rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(h.q_kPa, deviator_stress(h.sxx_kPa, h.syy_kPa, h.szz_kPa), rtol=1e-7, atol=1e-6)
    # solid volume is conserved: e follows eps_v exactly, e = e0 − (1 + e0) eps_v
    d = h[h.stage == "drained"]
    e0 = d.e.iloc[0]
    np.testing.assert_allclose(d.e, e0 - (1 + e0) * d.eps_v, rtol=0, atol=1e-8)
    assert (d.I < 1e-3).all() and (d.I > 0).all()
    jammed = h[h.Z >= 1]  # Zm ≥ Z holds whenever Z ≥ 1 (Zm = (2C − N1)/(N − N0 − N1))
    assert len(jammed) > 10 and (jammed.Zm >= jammed.Z - 1e-9).all()


def test_run_record(quick_runs):
    rec = json.loads((quick_runs["loose"] / "run.json").read_text())
    assert rec["versions"]["lammps_version"] >= 20250722
    assert "GRANULAR" in rec["versions"]["lammps_packages"]
    assert rec["plan"]["dt_over_scale"] == pytest.approx(0.2)
    assert rec["summary"]["drained"]["q_peak_kPa"] > 0
    for st in rec["stages"]:
        assert (quick_runs["loose"] / st["restart"]).exists()
    assert (quick_runs["loose"] / "input.lmp").read_text().count("run ") > 10


def test_cli_run_writes_run_folder(tmp_path):
    from lammps_triax.cli import main
    prog = tmp_path / "tiny.toml"
    prog.write_text(tiny_program())
    assert main(["run", str(prog), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    run = tmp_path / "out" / "tiny" / "tiny"
    for name in ("run.json", "history.csv", "input.lmp", "cloud.data", "stage1_compress.restart"):
        assert (run / name).exists(), name
    # a complete run is not overwritten without --force
    assert main(["run", str(prog), "--out", str(tmp_path / "out"), "--quiet"]) == 1
    assert main(["run", str(prog), "--out", str(tmp_path / "out"), "--quiet", "--resume"]) == 0
