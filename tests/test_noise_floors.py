"""Noise floors of the diagnosis (lammps_triax.discrepancy.noise): a feature whose seed scatter is
degenerate cannot carry more of χ² than its floor allows.  The case is the committed medium KFS
study's: a loose undrained sample that liquefies in every seed (p′_min 0.008 kPa, zero scatter)
against a lab p′_min of tens of kPa."""
import math

import numpy as np
import pandas as pd
import pytest

from lammps_triax.discrepancy.design import PlannedTest
from lammps_triax.discrepancy.noise import bound_floor, chi2_shares, lab_sigma, noise_table, sigma_d
from lammps_triax.discrepancy.runtable import Run, RunTable

P0 = 200.0


def table(values: dict[str, dict[str, list[float]]]) -> RunTable:
    """base runs with the given feature values per test and seed."""
    t = RunTable()
    for test_id, feats in values.items():
        n = len(next(iter(feats.values())))
        for s in range(n):
            t.add(Run("base", test_id, s + 1, None, None, pd.DataFrame(), 0.8, {k: v[s] for k, v in feats.items()}))
    return t


def planned(ids):
    return [PlannedTest(i, "undrained", P0, 0.9, 0.3, 0.2, mu_prep=0.2) for i in ids]


@pytest.mark.parametrize("liquefied", [0.0, 0.008, 0.4])
def test_a_liquefied_feature_with_zero_scatter_is_held_to_its_floor(liquefied):
    rng = np.random.default_rng(17)
    lab_pmin = float(rng.uniform(20.0, 60.0))             # the lab specimen did not liquefy
    ids = ["U1", "U2"]
    runs = table({i: {"p_min_kPa": [liquefied] * 4, "q_at_1pct_kPa": list(100 + rng.normal(0, 3, 4))} for i in ids})
    noise = noise_table(planned(ids), runs, seeds=(1, 2, 3, 4))
    floor = 0.05 * P0 / math.sqrt(12)
    assert noise.loc[("U1", "p_min_kPa"), "sigma"] >= floor
    sd = sigma_d(noise, "U1", "p_min_kPa", 4, 1.0, 0.01, 1e-4, 1.0)
    z = (lab_pmin - liquefied) / sd
    assert z <= (lab_pmin - liquefied) / floor + 1e-9
    assert z < 25          # the medium study had z = 230 on this feature
    # its share of χ² is what the floor allows, not all of it
    d = pd.Series({"U1:p_min_kPa": z, "U1:q_at_1pct_kPa": 3.0, "U2:q_at_1pct_kPa": -2.0})
    sh = chi2_shares(d)
    assert sh.index[0] == "U1:p_min_kPa" and sh["cumulative"].iloc[-1] == pytest.approx(1.0)
    assert sh["share"].iloc[0] == pytest.approx(z ** 2 / (z ** 2 + 13.0))


def test_the_floor_applies_to_bounded_features_only_and_only_near_the_bound():
    assert bound_floor("p_min_kPa", 0.01, P0, 0.05) == pytest.approx(0.05 * P0 / math.sqrt(12))
    assert bound_floor("p_min_kPa", 50.0, P0, 0.05) == 0.0          # not liquefied: its own scatter
    assert bound_floor("q_at_1pct_kPa", 0.01, P0, 0.05) == 0.0     # q may be ≈ 0 for other reasons
    assert bound_floor("eps_v_at_1pct", 0.0, P0, 0.05) == 0.0


def test_lab_resolution_floors_stresses_absolutely_and_relatively():
    assert lab_sigma("q_at_1pct_kPa", 20.0, 0.01, 1e-4, 1.0) == pytest.approx(math.hypot(0.2, 1.0))
    assert lab_sigma("E01_MPa", 80.0, 0.01, 1e-4, 1.0) == pytest.approx(0.8)
    assert lab_sigma("eps_v_at_1pct", 1.0, 0.01, 1e-4, 1.0) == pytest.approx(1e-4)
    # a stress feature with zero seed scatter: σ_d is at least the lab's absolute resolution
    runs = table({"U1": {"q_at_1pct_kPa": [100.0] * 3}, "U2": {"q_at_1pct_kPa": [100.0] * 3}})
    noise = noise_table(planned(["U1", "U2"]), runs, seeds=(1, 2, 3))
    assert sigma_d(noise, "U1", "q_at_1pct_kPa", 3, 1.0, 0.0, 1e-4, 1.0) >= 1.0


def test_a_row_from_a_features_own_seeds_is_held_to_the_same_floor():
    """The discrepancy table's row of a feature the pooled noise table lacks (σ from its own
    seeds): a zero-scatter liquefied p′ is held to the physical floor as in the pooled table, so
    its z is not the medium study's 230."""
    from lammps_triax.discrepancy.discrepancies import discrepancies
    from lammps_triax.discrepancy.noise import seed_sigma
    lab_pmin = 40.0
    runs = table({i: {"p_min_kPa": [0.008] * 4, "q_at_1pct_kPa": [100.0, 103.0, 98.0, 101.0]} for i in ("U1", "U2")})
    noise = noise_table(planned(["U2"]), runs, seeds=(1, 2, 3, 4))   # (pooled over U2 only: U1 not in it)
    lab = {"U1": {"p_min_kPa": lab_pmin, "q_at_1pct_kPa": 100.0}}
    df = discrepancies(planned(["U1"]), runs, lab, noise, seeds=(1, 2, 3, 4))
    row = df[(df["test"] == "U1") & (df["feature"] == "p_min_kPa")].iloc[0]
    floor = 0.05 * P0 / math.sqrt(12)
    assert row["seed_sd"] == pytest.approx(floor) and row["z"] == pytest.approx((lab_pmin - 0.008) / floor)
    assert row["z"] < 25
    # one formula: the pooled table's floor for the same values (U2) is the same number
    assert noise.loc[("U2", "p_min_kPa"), "sigma"] == pytest.approx(floor)
    assert seed_sigma("p_min_kPa", [0.008] * 4, P0, 0.10) == pytest.approx(0.10 * P0 / math.sqrt(12))
    assert math.isnan(seed_sigma("p_min_kPa", [0.008], P0))   # one seed: no scatter known
