"""Re-matching the densities under an extended model that changes the packings (Options.rematch).

The fake simulator's adhesion packs looser and, at a given preparation friction, to a lower
relative density (fake_simulator.ADHESION_E).  The "measured" tests come from the fake with a
hidden surface energy, prepared at known preparation frictions; their relative density is
against that material's own limits, as a lab's is.  Matched against the baseline's limits, the
extended model is prepared at the wrong friction; re-matched under its own lookup it must come
back to the frictions the data were made at (the independent number), and gain more.
"""
from __future__ import annotations

import numpy as np
import pytest

from fake_simulator import fake_run_specs, measured_tests
from lammps_triax.discrepancy import budget as B
from lammps_triax.discrepancy import mechanisms as M
from lammps_triax.discrepancy.options import Options
from lammps_triax.discrepancy.study import run_study
from lammps_triax.discrepancy.synthetic import write_measured
from lammps_triax.model.specs import Compress, Drained, Equilibrate, Output, RunSpec, Sample

EPS = 0.04
BASE = RunSpec(name="fake", sample=Sample(n=200), stages=(Compress(), Equilibrate(), Drained(rate=0.5, eps_a_end=EPS)),
               output=Output(history_every=100))
DEFS = [("SYN-dense-50", "drained", 50.0, 0.03, EPS), ("SYN-loose-50", "drained", 50.0, 0.2, EPS),
        ("SYN-dense-400", "drained", 400.0, 0.03, EPS), ("SYN-loose-400", "drained", 400.0, 0.2, EPS)]
MU = {d[0]: d[3] for d in DEFS}
CAL = ["SYN-dense-50", "SYN-loose-50"]
GAMMA = 30.0


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    root = tmp_path_factory.mktemp("rematch")
    rng = np.random.default_rng(4500)
    model = M.get("cohesion").apply(BASE, {"gamma": GAMMA}, M.Context(p_ref=141e3))
    folder = write_measured(root / "m", measured_tests(model, DEFS, rng))
    out = {}
    for rematch in (False, True):
        o = Options(seeds=(1, 2, 3), max_strain=EPS, calibrate=CAL, figures=False, jobs=1, calibration_budget=8,
                    max_mechanisms=1, rematch=rematch,
                    mechanisms=["interparticle_friction", "rolling_resistance", "hertz_mindlin", "cohesion"])
        out[rematch] = run_study(folder, BASE, root / f"o{rematch}", o, log=lambda *a: None, simulate=fake_run_specs)
    return out


def test_only_the_packing_mechanism_is_rematched(studies):
    s = studies[True]
    assert s.ranking.winner == "cohesion", s.ranking.decision
    assert s.packing_shift("cohesion") < -0.05                        # looser: a lower relative density
    assert abs(s.packing_shift("interparticle_friction")) < 0.02
    assert abs(s.packing_shift("rolling_resistance")) < 0.02          # the fake's rolling acts in shear only
    assert s.rematch_lookups == 2                                       # the calibration's start and the fitted model
    assert studies[False].rematch_lookups == 0


def test_rematched_frictions_are_the_ones_the_data_were_made_at(studies):
    s, plain = studies[True], studies[False]
    entry = s.path[0]
    cal_mu, held_mu = entry["calibration"]["rematched_mu_prep"], entry["rematched_mu_prep"]
    # at the fitted γ: the frictions the "measured" specimens were prepared at (lookup interpolation, rounding)
    for tid, mu in held_mu.items():
        assert abs(mu - MU[tid]) <= 0.02, (tid, mu, MU[tid])
    # the baseline's matching puts the loose tests far from them
    base_mu = {t.id: t.mu_prep for t in plain.tests}
    assert base_mu["SYN-loose-400"] - MU["SYN-loose-400"] > 0.04, base_mu
    assert set(cal_mu) == set(CAL)
    res = s.res
    assert res["path"][0]["rematched_mu_prep"]["held_out"] == held_mu


def test_rematching_gains(studies):
    g_on, g_off = studies[True].gain["gain"], studies[False].gain["gain"]
    assert g_on["mean"] >= 0.5 and g_on["lower95"] > 0, g_on
    assert g_on["mean"] > g_off["mean"] + 0.1, (g_on["mean"], g_off["mean"])


def test_rematch_lookups_are_counted(studies):
    s = studies[True]
    assert s.simulations.record()["matching"]["requested"] == B.path_counts(s)["matching"]
    assert B.path_counts(s)["matching"] == 3 * B.n_matching(s.options, s.tests)
    lo, hi = B.study_budget(s).counts["matching"]                       # the plan's range covers it
    assert lo == B.n_matching(s.options, s.tests) and hi >= 3 * lo
