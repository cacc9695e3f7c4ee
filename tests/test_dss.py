"""Cyclic simple shear (DSS) in a triclinic periodic cell, constant volume and drained.

Independent references: the amplitude the reversals must hit, an unchanged cell (constant
height and cross-section: the volume, the void ratio and the normal strains stay exactly
put), the definition r_u = 1 − σ′v/σ′v0 at constant total vertical stress, a continuous tilt
(a box flip would make γ jump by L_x/H), and for the drained variant the held σ′v.
"""
import json

import numpy as np
import pandas as pd
import pytest

from conftest import fast_compress, small_spec
from lammps_triax.runs.runner import run_spec
from lammps_triax.postprocess.history import read_history
from lammps_triax.model.specs import DSS, Equilibrate, Numerics, Output

TAU_AMP = 15e3   # Pa; the fast-compressed sample (conftest.fast_compress) holds it for two cycles, 20e3 not


def dss_spec(name, **kw):
    st = dict(rate=0.1, tau_amp=TAU_AMP, max_cycles=2) | kw
    # the stress-controlled vertical side uses fix deform/pressure, which needs remap x
    return small_spec(name, n=250, mu_prep=0.3, output=Output(history_every=200),
                      stages=(fast_compress(), Equilibrate(), DSS(**st)), numerics=Numerics(remap="x"))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("dss")
    run_spec(dss_spec("height"), base / "height", progress=False)
    run_spec(dss_spec("stress", vertical="stress", stop_on=("gamma_da",), max_cycles=1), base / "stress",
             progress=False)
    return base


def _tables(folder):
    h = read_history(folder)
    return (h[h.stage == "dss"].reset_index(drop=True), pd.read_csv(folder / "stage3_shear.csv"),
            pd.read_csv(folder / "stage3_reversals.csv"))


def test_tau_reverses_at_the_amplitude(runs):
    for name, n in (("height", 4), ("stress", 2)):
        _, shear, rev = _tables(runs / name)
        assert len(rev) == n, name
        ratio = rev.tau_kPa.abs() / (TAU_AMP / 1e3)
        assert ((ratio >= 1.0) & (ratio <= 1.05)).all(), (name, ratio.tolist())
        assert (np.sign(rev.tau_kPa) == rev.direction).all()
        assert rev.direction.tolist() == [(-1) ** k for k in range(n)]
        # the stage starts from τ ≈ 0 (the shear stresses of the isotropic cell are relaxed first)
        assert abs(shear.tau_kPa.iloc[0]) < 0.02 * TAU_AMP / 1e3
        assert (shear.tau_kPa.abs() <= 1.05 * TAU_AMP / 1e3).all()


def test_constant_volume_variant_keeps_the_cell(runs):
    u, shear, rev = _tables(runs / "height")
    assert (u.eps_a == 0).all() and (u.eps_v == 0).all()
    assert np.abs(u.e / u.e.iloc[0] - 1).max() <= 1e-12
    # undrained: σ′v falls, r_u = 1 − σ′v/σ′v0 (constant total vertical stress): one σ′v0 on every
    # row, the first row's σ′v (taken when the stage opens; the row comes from the next run's
    # setup, which recomputes the forces: 1e-8 apart)
    sv0 = shear.sv_kPa / (1 - shear.r_u)
    np.testing.assert_allclose(sv0, sv0.iloc[0], rtol=1e-8)
    assert sv0.iloc[0] == pytest.approx(shear.sv_kPa.iloc[0], rel=1e-6)
    assert (np.diff(rev.sv_kPa[0::2]) < 0).all() and (np.diff(rev.sv_kPa[1::2]) < 0).all()


def test_no_box_flip(runs):
    """γ moves by at most rate·Δt·(1 + rounding) between rows: a flip would jump by L_x/H."""
    for name in ("height", "stress"):
        _, shear, _ = _tables(runs / name)
        step = np.abs(np.diff(shear.gamma)) / np.diff(shear.time_s)
        assert step.max() <= 0.1 * 1.05, name
        assert "flip no" in (runs / name / "input.lmp").read_text()


def test_drained_variant_holds_the_vertical_stress(runs):
    u, shear, _ = _tables(runs / "stress")
    sv0 = shear.sv_kPa.iloc[0]
    assert (np.abs(shear.sv_kPa / sv0 - 1) < 0.01).all()
    assert np.abs(u.eps_v).max() > 1e-4          # the height is free: the volume changes


def test_cycle_table_and_summary(runs):
    rec = json.loads((runs / "height" / "run.json").read_text())
    (s,) = rec["summary"]["cyclic"]
    assert s["kind"] == "dss" and s["reversals"] == 4 and s["stopped_by"] == "max_cycles"
    cyc = pd.read_csv(runs / "height" / "cycles.csv")
    assert len(cyc) == 2 and cyc.complete.all()
    assert ((cyc.overshoot_max >= 1) & (cyc.overshoot_max <= 1.05)).all()
    assert (np.diff(cyc.sv_min_kPa) < 0).all()
