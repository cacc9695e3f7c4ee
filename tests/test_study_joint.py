"""Two mechanisms hidden at once, in seconds (the closed-form fake of ``fake_simulator.py``).

The "measured" data hide interparticle friction μ and the contact modulus Ec together, each
drawn inside the test from a seeded generator over the ranges of test_study_fake.py; the study,
given the baseline without either, must select both by the extended BIC (the ranking names
one, the forward selection adds the other), calibrate both jointly within the single-mechanism
tolerances of the hidden values, and gain at least half of the held-out curve error back.
Stopping the selection at the ranking's winner, or a ranking that always names a mechanism
that is not hidden, must fail the same checks.
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
from verdicts import verdict_set

from fake_simulator import fake_run_specs, measured_tests
from lammps_triax.discrepancy import joint
from lammps_triax.discrepancy import mechanisms as M
from lammps_triax.discrepancy.ranking import rank_mechanisms
from lammps_triax.discrepancy.report import cause_line
from lammps_triax.discrepancy.study import run_study
from lammps_triax.discrepancy.synthetic import write_measured
from test_study_fake import BASE, DEFS, DRAWS, MIN_GAIN, TOLERANCE, draw, options

HIDDEN = ("interparticle_friction", "contact_stiffness")
PNAME = {m: DRAWS[m][0] for m in HIDDEN}


def hidden_data(folder, seed: int = 4200):
    """Measured tests of the baseline with both mechanisms at drawn values: (values, folder)."""
    rng = np.random.default_rng(seed)
    values = {m: draw(m, rng) for m in HIDDEN}
    model = M.apply_all(BASE, [(m, {PNAME[m]: values[m]}) for m in HIDDEN], M.Context())
    return values, write_measured(folder, measured_tests(model, DEFS, rng))


def study_of(folder, out, **kw):
    return run_study(folder, BASE, out, options(**kw.pop("opts", {})), log=lambda *a: None,
                     simulate=fake_run_specs, **kw)


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    root = tmp_path_factory.mktemp("joint")
    values, folder = hidden_data(root / "measured")
    return values, folder, study_of(folder, root / "out"), root


def off_by(fitted: dict, values: dict) -> dict:
    return {m: fitted[PNAME[m]] / values[m] - 1 for m in HIDDEN}


def test_two_hidden_mechanisms_are_selected_and_calibrated_jointly(two):
    values, _, study, _ = two
    res = study.res
    assert not verdict_set(res, set(HIDDEN), MIN_GAIN), verdict_set(res, set(HIDDEN), MIN_GAIN)
    cal = res["calibration"]
    assert set(cal["mechanisms"]) == set(HIDDEN) and set(cal["parameters"]) == set(PNAME.values())
    assert cal["method"].startswith("gp_calibration.calibrate") and not cal["kept_baseline"]   # the default
    err = off_by(cal["fitted"], values)
    assert all(abs(err[m]) <= TOLERANCE[m] for m in HIDDEN), (values, cal["fitted"], err)
    assert cal["objective_after"] < cal["objective_before"]
    # the model held out is the calibrated set: both fields in the "after" runs
    spec = study.table.rows(study.path[-1]["held_out_purpose"])[0].spec.material
    assert (spec.friction, spec.Ec) == (cal["fitted"]["mu"], cal["fitted"]["Ec"])
    mechs = res["mechanisms"]
    assert [m["name"] for m in mechs] == res["ranking"]["selection"]["selected"]
    for m in mechs:
        for pname, p in m["parameters"].items():
            assert p["value"] == cal["fitted"][pname] and p["interval"][0] <= p["value"] <= p["interval"][1]
            assert not p["on_bound"] and p["plausible"] and not p["outside_plausible"]
        assert m["not_separable_from"] == []


def test_every_combination_tried_is_reported(two):
    """Every set on the path calibrated and held out, the others the residual steps tried with
    the reason; the second mechanism pays on every count."""
    _, _, study, _ = two
    res = study.res
    combos = res["combinations"]
    path = [c for c in combos if c["on_forward_path"]]
    model = [m["name"] for m in res["mechanisms"]]
    assert [c["mechanisms"] for c in path] == [model[:1], model]
    assert [p["mechanisms"] for p in res["path"]] == [model[:1], model]
    assert combos[0] == path[0] and path[-1]["selected"] and sum(c["selected"] for c in combos) == 1
    tried = {tuple(c["mechanisms"]) for p in res["path"] if p["residual"] for c in p["residual"]["tried"]}
    assert {tuple(c["mechanisms"]) for c in combos} == tried | {tuple(model[:1])}
    for c in path:
        assert c["calibration_error"] > 0 and all(np.isfinite(c["held_out_error"])) and c["reason"] is None
    for c in combos:
        if not c["on_forward_path"]:
            assert c["calibration_error"] is None and c["held_out_error"] is None and c["reason"] == joint.NOT_ON_PATH
        assert c["chi2"] >= 0 and 1 <= c["k"] <= len(c["mechanisms"])   # k: the rank (a null signature adds none)
    # the residual of the winner alone asks for the second; the second pays on calibration and held-out error
    r0 = res["path"][0]["residual"]
    assert r0["added"] == model[1] and r0["delta_bic"] < 0
    one, both = path
    assert both["calibration_error"] < one["calibration_error"] and both["held_out_error"][0] < one["held_out_error"][0]
    assert both["held_out_error"][0] == pytest.approx(res["error_after"])    # the headline is the selected set's
    assert both["held_out_gain"]["mean"] == pytest.approx(res["gain"]["mean"])
    assert both["held_out_gain"]["mean"] > one["held_out_gain"]["mean"]
    assert {"cal0", "joint1-cal0", "after", "joint1-after"} <= set(study.table.purposes())
    report = (study.out / "report.md").read_text()
    assert "**Causes (calibrated jointly, in the order added):** " + " + ".join(model) in report
    assert "## Combinations tried" in report and report.count(joint.NOT_ON_PATH) == len(combos) - 2


def test_stopping_at_the_winner_fails_the_checks(two, monkeypatch):
    """The feature switched off (the path cut after the ranking's winner): the single calibrated
    mechanism absorbs the other's effect and misses its hidden value; the checks fail."""
    values, folder, _, root = two
    monkeypatch.setattr(joint, "calibrate_path", functools.partial(joint.calibrate_path, max_mechanisms=1))
    res = study_of(folder, root / "out-cut").res
    assert verdict_set(res, set(HIDDEN), MIN_GAIN)
    w = res["cause"]
    assert res["calibration"]["mechanisms"] == [w] and [m["name"] for m in res["mechanisms"]] == [w]
    assert abs(res["calibration"]["fitted"][PNAME[w]] / values[w] - 1) > TOLERANCE[w]


@pytest.mark.parametrize("const", ["hertz_mindlin", "rolling_resistance"])
def test_a_constant_answer_fails(two, const):
    """A ranking that always names a mechanism that is not hidden: the selection starts from it,
    so the selected set is not the hidden one and the checks fail."""
    _, folder, _, root = two

    def ranker(d, sig, **kw):
        r = rank_mechanisms(d, sig, **kw)
        return dataclasses.replace(r, winner=const, decision=f"{const} (constant answer)")
    res = study_of(folder, root / f"out-{const}", ranker=ranker).res
    assert res["cause"] == const and verdict_set(res, set(HIDDEN), MIN_GAIN)


def test_joint_gp_calibration_gives_intervals(two):
    """--calibration gp on the stacked vector: within its budget, never worse than the start, an
    interval for every parameter of the set that covers its value."""
    values, folder, _, root = two
    res = study_of(folder, root / "out-gp", opts=dict(calibration="gp", calibration_budget=16)).res
    cal = res["calibration"]
    assert len(cal["mechanisms"]) == 2 and len(cal["evaluations"]) == 16
    assert cal["objective_after"] <= cal["objective_before"]
    for m in res["mechanisms"]:
        for p in m["parameters"].values():
            lo, hi = p["interval"]
            assert lo <= p["value"] <= hi
    assert res["gain"]["mean"] >= MIN_GAIN


def test_not_separable_mechanisms_are_never_named_alone():
    res = {"cause": "a", "mechanisms": [{"name": "a", "not_separable_from": []},
                                        {"name": "b", "not_separable_from": ["c", "d"]}]}
    line = cause_line(res)
    assert line == ("**Causes (calibrated jointly, in the order added):** a + one of b or c or d "
                    "(not separable by these features)")
    res = {"cause": "a", "mechanisms": [{"name": "a", "not_separable_from": ["e"]}]}
    assert cause_line(res) == "**Cause:** one of a or e (not separable by these features)"
    assert cause_line({"cause": "a", "mechanisms": [{"name": "a", "not_separable_from": []}]}) == "**Cause:** a"
    assert cause_line({"cause": None}) == "**Cause:** none named"


def test_a_joint_calibration_worse_than_its_start_keeps_the_baseline(two, monkeypatch):
    """Study.calibrate with a tuple fits the set jointly; never worse than the start applies to the
    set: every evaluation worse than the baseline keeps the baseline for all its parameters."""
    from lammps_triax.discrepancy.checks import validate_options
    from lammps_triax.discrepancy.study import Study
    _, folder, _, root = two
    opts = options()
    study = Study(validate_options(folder, BASE, root / "out-worse", opts), BASE, root / "out-worse", opts,
                  log=lambda *a: None, simulate=fake_run_specs)
    study.match_densities()
    study.baseline()
    honest = study.error

    def worse(purpose, t, seeds=None):
        e, se = honest(purpose, t, seeds)
        return (honest("base", t, seeds)[0] + 0.1, se) if purpose.startswith("cal") else (e, se)
    monkeypatch.setattr(study, "error", worse)
    cal = study.calibrate(HIDDEN, {m: 0.0 for m in HIDDEN})
    assert cal["mechanisms"] == list(HIDDEN) and cal["parameters"] == ["mu", "Ec"]
    assert len(cal["evaluations"]) >= 3 and all(set(e["values"]) == {"mu", "Ec"} for e in cal["evaluations"])
    assert cal["kept_baseline"] and cal["objective_after"] == cal["objective_before"]
    assert study.calibrated_spec(cal) == BASE and cal["spec_material"] == dataclasses.asdict(BASE.material)
