"""Pieces of the diagnosis pipeline on inputs with known answers (no simulations)."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from lammps_triax.discrepancy.curves import curve_features, mean_curve, model_error, rank_feature_names, strain_points
from lammps_triax.discrepancy.design import PlannedTest
from lammps_triax.discrepancy.matching import DensityLookup
from lammps_triax.discrepancy.measured import target_rd
from lammps_triax.discrepancy.noise import noise_table
from lammps_triax.discrepancy.runtable import Run, RunTable
from lammps_triax.discrepancy.synthetic import Noise, SyntheticTest, with_noise, write_measured
from lammps_triax.lab.kfsdb import LabDatabase


def analytic_drained(n=401, eps_end=0.04, qmax=300.0, e50=0.004, p0=100.0):
    """q = qmax tanh(ε/ε0), ε_v = 0.3 ε − 20 ε² (contraction, then dilation), p = p0 + q/3."""
    ea = np.linspace(0.0, eps_end, n)
    q = qmax * np.tanh(ea / e50)
    return pd.DataFrame({"eps_a": ea, "eps_v": 0.3 * ea - 20.0 * ea ** 2, "q_kPa": q, "p_kPa": p0 + q / 3,
                         "u_kPa": np.nan, "e": 0.7})


def test_curve_features_on_an_analytic_curve():
    c = analytic_drained()
    f = curve_features(c, "drained", 0.04)
    assert strain_points(0.04) == (0.005, 0.01, 0.02)
    for eps, lab in ((0.005, "0p5pct"), (0.01, "1pct"), (0.02, "2pct")):
        assert f[f"q_at_{lab}_kPa"] == pytest.approx(300 * math.tanh(eps / 0.004), rel=1e-3)
        assert f[f"eps_v_at_{lab}"] == pytest.approx(0.3 * eps - 20 * eps ** 2, abs=1e-6)
    assert f["eps_v_max"] == pytest.approx(0.3 ** 2 / 80, rel=1e-3)           # at ε = 0.3/40
    assert f["dil_min"] == pytest.approx(0.3 - 40 * (0.04 - 0.00125), abs=1e-6)   # one-sided window at the end
    # a curve cut at a smaller strain: the features are those of the cut curve
    g = curve_features(c, "drained", 0.012)
    assert "q_at_2pct_kPa" not in g and g["eps_a_end"] <= 0.012
    names = rank_feature_names("drained", 0.04)
    assert "q_at_2pct_kPa" in names and "eps_v_at_1pct" in names and "eta_cs" not in names


def test_mean_curve_and_jackknife_error():
    lab = analytic_drained()
    up, down = lab.copy(), lab.copy()
    up["q_kPa"] *= 1.1
    down["q_kPa"] *= 0.9
    m = mean_curve([up, down])
    assert np.interp(0.02, m.eps_a, m.q_kPa) == pytest.approx(np.interp(0.02, lab.eps_a, lab.q_kPa), rel=1e-6)
    e, se = model_error([up, down], lab, "drained")
    assert e == pytest.approx(0.0, abs=1e-6)
    # leaving one out gives an error of 0.1 of q (normalised by the range of q, eps_v exact): 0.05 mean
    assert se == pytest.approx(0.0, abs=1e-9)                                # both halves equally wrong
    e3, se3 = model_error([up, up, lab], lab, "drained")
    assert e3 > 0 and se3 > 0


def test_density_lookup_inverts_and_flags_outside_targets():
    lk = DensityLookup(100.0, [0.0, 0.1, 0.2, 0.3, 0.51], [0.55, 0.62, 0.61, 0.72, 0.80], [])
    assert list(lk.e_fit) == pytest.approx([0.55, 0.615, 0.615, 0.72, 0.80])   # isotonic: one violation pooled
    assert (lk.e_min, lk.e_max) == (0.55, 0.80)
    mu, inside = lk.mu_for_rd(0.5)                                             # e = 0.675
    # the plateau 0.1-0.2 is passed at its start, then linear up to (0.3, 0.72)
    assert inside and mu == pytest.approx(0.1 + 0.2 * (0.675 - 0.615) / (0.72 - 0.615))
    assert lk.rd(0.675) == pytest.approx(0.5)
    mu, inside = lk.mu_for_e(0.9)
    assert not inside and mu == 0.51
    # limits at another pressure (the study's 100 kPa): RD uses them, e0(μ) stays this p′0's
    lk100 = DensityLookup(400.0, lk.mu, lk.e, [], limits=(0.60, 0.85), limit_p_kPa=100.0)
    assert lk100.rd(0.725) == pytest.approx(0.5)
    assert lk100.mu_for_rd(0.5)[0] == pytest.approx(0.3 + 0.21 * (0.725 - 0.72) / 0.08)


def test_noise_pooling():
    """σ of a modulus: relative scatter pooled over the tests of a density group, with the ν/(ν − 2)
    factor; a group with too few degrees of freedom falls back to the pool of the whole kind."""
    vals = {"A": ([10.0, 12.0, 11.0, 13.0], 0.5), "B": ([20.0, 22.0, 26.0, 24.0], 0.55),
            "C": ([30.0, 33.0, 36.0, 31.0], 0.9), "D": ([40.0, 50.0, 45.0, 47.0], 0.92),
            "E": ([5.0, 6.0, 5.5], 0.2)}
    runs = RunTable()
    for tid, (v, _) in vals.items():
        for s, x in enumerate(v, start=1):
            runs.add(Run("base", tid, s, None, None, None, float("nan"), {"E01_MPa": x}))
    tests = [PlannedTest(tid, "drained", 100.0, 0.7, rd, 0.004) for tid, (_, rd) in vals.items()]   # no strain points
    nt = noise_table(tests, runs, seeds=(1, 2, 3, 4))

    def c(ids):
        w = [(len(vals[i][0]) - 1, np.var(vals[i][0], ddof=1) / np.mean(vals[i][0]) ** 2) for i in ids]
        nu = sum(n for n, _ in w)
        return math.sqrt(sum(n * r for n, r in w) / nu * nu / (nu - 2))
    for i, group in (("A", "AB"), ("B", "AB"), ("C", "CD"), ("D", "CD"), ("E", "ABCDE")):
        assert nt.loc[(i, "E01_MPa"), "sigma"] == pytest.approx(c(group) * np.mean(vals[i][0])), i
    assert nt.loc[("E", "E01_MPa"), "dof"] == 14


def test_synthetic_tests_read_back_as_lab_data(tmp_path):
    c = analytic_drained()
    noisy = with_noise(c, "drained", np.random.default_rng(0), Noise(q_kPa=1.0, eps_v=1e-4))
    assert noisy["q_kPa"].iloc[0] == c["q_kPa"].iloc[0]                       # reference row untouched
    assert 0.5 < np.std(noisy["q_kPa"] - c["q_kPa"]) < 1.5
    t = SyntheticTest("SYN-1", "drained", noisy, e0=0.7, ID0=0.42)
    u = SyntheticTest("SYN-U", "undrained", c.assign(eps_v=np.nan), e0=0.66, ID0=0.81)
    write_measured(tmp_path, [t, u])
    db = LabDatabase(tmp_path)
    lt = db.load("SYN-1")
    assert lt.kind == "drained" and lt.e0 == pytest.approx(0.7) and target_rd(lt) == pytest.approx(0.42)
    np.testing.assert_allclose(lt.curve["q_kPa"], noisy["q_kPa"], rtol=1e-9)
    np.testing.assert_allclose(lt.curve["eps_v"], noisy["eps_v"], atol=1e-11)
    lu = db.load("SYN-U")
    assert lu.kind == "undrained" and target_rd(lu) == pytest.approx(0.81)
    np.testing.assert_allclose(lu.curve["p_kPa"], c["p_kPa"], rtol=1e-9)
    np.testing.assert_allclose(lu.curve["q_kPa"], c["q_kPa"], rtol=1e-9)


def test_diagnose_cli_is_wired():
    out = subprocess.run([sys.executable, "-m", "lammps_triax", "diagnose", "--help"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and "--baseline" in out.stdout and "--matching" in out.stdout
