"""The targets of a diagnosis (lammps_triax/discrepancy/targets.py).

The lab's stiffness exponents per density group must be those the database's own
characterisation computed (../shared/kfsdb/stiffness_exponents.csv, by its characterize.py: other
code); on a fake study with a hidden friction the targets must be the before/after of the runs
the study ended with, and ``met`` must follow its tolerance.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fake_simulator import fake_run_specs, measured_tests, shear_curve
from lammps_triax.discrepancy import mechanisms as M
from lammps_triax.discrepancy import targets as T
from lammps_triax.discrepancy.curves import curve_features
from lammps_triax.discrepancy.joint import calibrated_spec
from lammps_triax.discrepancy.measured import load_measured
from lammps_triax.discrepancy.options import Options
from lammps_triax.discrepancy.study import run_study
from lammps_triax.discrepancy.synthetic import write_measured
from lammps_triax.model.specs import Compress, Drained, Equilibrate, Output, RunSpec, Sample

KFSDB = Path(__file__).resolve().parents[2] / "shared" / "kfsdb"
EPS = 0.25
BASE = RunSpec(name="fake", sample=Sample(n=200), stages=(Compress(), Equilibrate(), Drained(rate=0.5, eps_a_end=EPS)),
               output=Output(history_every=100))
DEFS = [("SYN-dense-50", "drained", 50.0, 0.03, EPS), ("SYN-dense-200", "drained", 200.0, 0.03, EPS),
        ("SYN-dense-400", "drained", 400.0, 0.03, EPS), ("SYN-loose-50", "drained", 50.0, 0.2, EPS),
        ("SYN-loose-400", "drained", 400.0, 0.2, EPS), ("SYN-U-200", "undrained", 200.0, 0.3, 0.1)]


@pytest.mark.skipif(not (KFSDB / "tests.csv").exists(), reason="needs ../shared/kfsdb")
def test_lab_exponents_are_the_databases():
    ref = pd.read_csv(KFSDB / "stiffness_exponents.csv")
    ref = ref[ref["modulus"] == "E01"]
    lab = {t.id: t for t in load_measured(KFSDB)}
    checked = 0
    for _, r in ref.iterrows():
        g = r["group"].split()[0]
        if g not in ("loose", "medium", "dense"):
            continue
        ts = [lab[i] for i in r["tests"].split()]
        E = [curve_features(t.curve, "drained", 0.25)["E01_MPa"] for t in ts]
        n, se = T._exponent([t.p0_kPa for t in ts], E)
        assert abs(n - r["n"]) < 0.02, (g, n, r["n"])
        assert {T._group(type("P", (), {"lab": t})) for t in ts} == {g}
        checked += 1
    assert checked == 3


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("targets")
    rng = np.random.default_rng(4400)
    model = M.get("interparticle_friction").apply(BASE, {"mu": 0.47}, M.Context())
    folder = write_measured(root / "m", measured_tests(model, DEFS, rng))
    lab = load_measured(folder)
    for t in lab:        # the fake data carry no density groups: name them as the database does
        t.meta["density_group"] = "dense (e0 < 0.78)" if "dense" in t.id else "loose (e0 > 0.93)" if "loose" in t.id else "none"
    o = Options(seeds=(1, 2, 3), max_strain=EPS, calibrate=["SYN-dense-200", "SYN-loose-50"], figures=False, jobs=1,
                calibration_budget=6, max_mechanisms=1)
    return run_study(lab, BASE, root / "o", o, log=lambda *a: None, simulate=fake_run_specs)


def test_targets_are_the_runs_the_study_ended_with(study):
    tg = {x["name"]: x for x in study.res["targets"]}
    assert study.path and study.path[0]["mechanisms"] == ["interparticle_friction"]
    g = tg["held-out curve-error reduction"]
    assert g["after"] == pytest.approx(study.res["gain"]["mean"])
    assert g["met"] == (g["after"] >= T.MIN_GAIN and g["lower95"] > 0)
    fitted = calibrated_spec(study, study.calibration)
    assert fitted.material.friction != BASE.material.friction
    tests = {t.id: t for t in study.tests}

    def phi_peak(model, tid, seeds):    # the fake's closed form, not the study's run table
        return np.mean([curve_features(shear_curve(study.spec_for_test(model, tests[tid], s, "x"), "drained", EPS)[0],
                                       "drained", EPS)["phi_peak_deg"] for s in seeds])
    for tid in ("SYN-dense-200", "SYN-loose-50"):
        x = tg[f"peak friction angle {tid}"]
        assert x["after"] == pytest.approx(phi_peak(fitted, tid, study.options.calibration_seeds))
        assert x["before"] == pytest.approx(phi_peak(BASE, tid, study.options.seeds))
        assert abs(x["after"] - x["lab"]) < abs(x["before"] - x["lab"])       # the hidden friction is the cause
        assert x["met"] == (abs(x["after"] - x["lab"]) <= T.PHI_TOL_DEG)
        assert f"friction angle at the end of drained shear {tid} (25 %)" in tg
    # only the dense group has three tests at two or more pressures
    assert [k for k in tg if k.startswith("stiffness exponent")] == ["stiffness exponent n of E01, dense group"]
    n = tg["stiffness exponent n of E01, dense group"]
    assert n["tests"] == ["SYN-dense-50", "SYN-dense-200", "SYN-dense-400"]
    p0 = [50.0, 200.0, 400.0]
    E = [np.mean([study.table.features("base", tid, s)["E01_MPa"] for s in study.options.seeds]) for tid in n["tests"]]
    assert n["before"] == pytest.approx(np.polyfit(np.log(p0), np.log(E), 1)[0], rel=1e-9)
    assert n["met"] == (abs(n["after"] - n["lab"]) <= T.N_TOL)
    assert "Targets" in (Path(study.out) / "report.md").read_text()


def test_target_tests_may_be_held_out_tests(study, tmp_path):
    """``Options.target_tests`` names the friction-angle targets' tests apart from the calibration
    (the KFS study's targets TMD8/13/23, calibrated at three pressures): a held-out target test is
    held to its held-out runs (every seed) of the calibrated model; a test that is not a drained
    one of the study is a one-line error before anything runs."""
    import dataclasses

    from lammps_triax.discrepancy.study import Study
    from lammps_triax.model.validation import SpecError
    saved = study.options
    try:
        study.options = dataclasses.replace(saved, target_tests=["SYN-dense-400"])
        tg = {x["name"]: x for x in T.study_targets(study)}
    finally:
        study.options = saved
    assert [k for k in tg if "friction angle" in k] == ["peak friction angle SYN-dense-400",
                                                         "friction angle at the end of drained shear SYN-dense-400 (25 %)"]
    fitted = calibrated_spec(study, study.calibration)
    t = next(t for t in study.tests if t.id == "SYN-dense-400")
    assert t.role == "held-out"
    after = np.mean([curve_features(shear_curve(study.spec_for_test(fitted, t, s, "x"), "drained", EPS)[0],
                                    "drained", EPS)["phi_peak_deg"] for s in study.options.seeds])
    assert tg["peak friction angle SYN-dense-400"]["after"] == pytest.approx(after)
    for bad, msg in ((["SYN-U-200"], "SYN-U-200: undrained"), (["TMD8"], "target test 'TMD8' unknown")):
        with pytest.raises(SpecError, match=msg):
            Study([x.lab for x in study.tests], BASE, tmp_path / "bad", dataclasses.replace(saved, target_tests=bad),
                  log=lambda *a: None, simulate=fake_run_specs)


@pytest.fixture(scope="module")
def two_effects(tmp_path_factory):
    """A fake study whose data hide a higher friction and a rough-contact stiffness exponent m,
    allowed one mechanism: it fits the friction and misses the dense group's n of E01."""
    root = tmp_path_factory.mktemp("needs")
    rng = np.random.default_rng(4401)
    mu, m = float(rng.uniform(0.6, 0.7)), float(rng.uniform(0.6, 0.8))
    model = M.apply_all(BASE, [("interparticle_friction", {"mu": mu}), ("stiffness_exponent", {"m": m})], M.Context())
    folder = write_measured(root / "m", measured_tests(model, DEFS, rng))
    lab = load_measured(folder)
    for t in lab:
        t.meta["density_group"] = "dense (e0 < 0.78)" if "dense" in t.id else "loose (e0 > 0.93)" if "loose" in t.id else "none"
    o = Options(seeds=(1, 2, 3), max_strain=EPS, calibrate=["SYN-dense-200", "SYN-loose-50"], figures=False, jobs=1,
                calibration_budget=6, max_mechanisms=1)
    return run_study(lab, BASE, root / "o", o, log=lambda *a: None, simulate=fake_run_specs), m


def test_a_missed_target_names_the_physics_it_needs(two_effects, study):
    """The missed n of E01 names the hidden stiffness exponent, at about its hidden value, and not
    the friction, the contact modulus or the adhesion; the effect it rests on is the fake's own
    closed form (probe against baseline, paired signature seeds), not the study's run table; targets that are met
    carry no ``needs`` (the study with the friction alone hidden needs nothing)."""
    st, m_hidden = two_effects
    assert [p["mechanisms"] for p in st.path] == [["interparticle_friction"]]
    tg = {x["name"]: x for x in st.res["targets"]}
    n = tg["stiffness exponent n of E01, dense group"]
    assert not n["met"] and n["lab"] - n["after"] > T.N_TOL
    needs = n["needs"]
    assert needs["gap"] == pytest.approx(n["lab"] - n["after"])
    assert "stiffness_exponent" in needs["closes"]
    assert not {"interparticle_friction", "contact_stiffness", "cohesion"} & set(needs["closes"])
    c = {x["mechanism"]: x for x in needs["candidates"]}
    assert abs(c["stiffness_exponent"]["needed_value"] - m_hidden) < 0.15
    assert c["stiffness_exponent"]["model_value"] == 0.0
    # the effect, from the fake's closed form
    tests = {t.id: t for t in st.tests}
    probe, _ = M.get("stiffness_exponent").probe(BASE, st.ctx)

    def n_of(spec, seed):
        E = [curve_features(shear_curve(st.spec_for_test(spec, tests[tid], seed, "x"), "drained", EPS)[0],
                            "drained", EPS)["E01_MPa"] for tid in n["tests"]]
        return np.polyfit(np.log([tests[tid].p0_kPa for tid in n["tests"]]), np.log(E), 1)[0]
    effect = np.mean([n_of(probe, s) - n_of(BASE, s) for s in st.options.signature_seeds])
    assert c["stiffness_exponent"]["effect"] == pytest.approx(effect, rel=1e-6)
    assert all("needs" not in x for x in st.res["targets"] if x["met"])
    assert all("needs" not in x for x in study.res["targets"] if x["met"])
    report = (Path(st.out) / "report.md").read_text()
    assert "would be closed by" in report and "stiffness_exponent (m 0 →" in report


def test_a_probe_across_the_liquefaction_floor_is_a_threshold_not_a_slope():
    """A p′_min whose baseline liquefies (below 5 % of p′0) and whose friction probe does not has no
    slope to extrapolate: ``needs`` lists the friction as a threshold between the model's μ and one
    step on, and does not call it closing.  The same probe on a test that liquefies on neither side
    is a slope, and closes where the value it asks is plausible."""
    from types import SimpleNamespace

    from lammps_triax.discrepancy.needs import target_needs

    class Stub:
        options = SimpleNamespace(seeds=(1, 2, 3), signature_seeds=(1,), liquefied_fraction=0.05)
        sig_steps = {"interparticle_friction": 0.1, "contact_stiffness": 0.69}

        def _signature_reference(self, name):
            return "base"

    def values(base, friction, ec):
        table = {("base", s): v for s, v in zip((1, 2, 3), base)}
        table[("sig-interparticle_friction", 1)] = friction
        table[("sig-contact_stiffness", 1)] = ec
        return lambda purpose, seed: table.get((purpose, seed), float("nan"))

    target = {"feature": "p_min_kPa", "lab": 46.0, "after": 0.1, "tolerance": 25.0}
    liquefied = target_needs(Stub(), target, values((0.1, 0.2, 0.15), 114.0, 0.3), 100.0, BASE)
    c = {x["mechanism"]: x for x in liquefied["candidates"]}
    assert c["interparticle_friction"]["threshold"] and not c["interparticle_friction"]["closes"]
    assert "between μ 0.34 and 0.44" in c["interparticle_friction"]["reason"]
    assert not c["contact_stiffness"]["resolvable"]
    assert liquefied["closes"] == [] and "threshold" in liquefied["summary"]
    target = {"feature": "p_min_kPa", "lab": 80.0, "after": 60.0, "tolerance": 5.0}
    linear = target_needs(Stub(), target, values((60.0, 61.0, 59.0), 75.0, 60.5), 100.0, BASE)
    c = {x["mechanism"]: x for x in linear["candidates"]}
    assert "threshold" not in c["interparticle_friction"]
    assert c["interparticle_friction"]["needed_value"] == pytest.approx(0.34 + 20.0 * 0.1 / 15.0)
    assert linear["closes"] == ["interparticle_friction"]
