"""The study planner (lammps_triax/discrepancy/budget.py) against what a study runs, and the
shear at one inertial number (Options.inertial_number).

The simulations a (fake) study requests, counted as they go through its simulator, must equal
the planner's formulas for the path the study took, and lie within the plan's range made before
it ran; the shear steps at one inertial number are checked by hand.
"""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fake_simulator import fake_run_specs, measured_tests
from lammps_triax.discrepancy import budget as B
from lammps_triax.discrepancy import mechanisms as M
from lammps_triax.discrepancy.measured import load_measured
from lammps_triax.discrepancy.options import Options
from lammps_triax.discrepancy.report import write_report
from lammps_triax.discrepancy.study import Study, run_study
from lammps_triax.discrepancy.synthetic import write_measured
from lammps_triax.lammps.plan import build_plan
from lammps_triax.model.rates import rate_for_inertial_number
from lammps_triax.model.specs import Compress, Drained, Equilibrate, Output, RunSpec, Sample
from lammps_triax.model.validation import SpecError

ROOT = Path(__file__).resolve().parents[1]
EPS = 0.04
BASE = RunSpec(name="fake", sample=Sample(n=200), stages=(Compress(), Equilibrate(), Drained(rate=0.5, eps_a_end=EPS)),
               output=Output(history_every=100))
DEFS = [("SYN-dense-50", "drained", 50.0, 0.03, EPS), ("SYN-loose-50", "drained", 50.0, 0.2, EPS),
        ("SYN-dense-400", "drained", 400.0, 0.03, EPS), ("SYN-U-200", "undrained", 200.0, 0.1, EPS)]
CAL = ["SYN-dense-50", "SYN-loose-50"]


def options(**kw) -> Options:
    return Options(**{**dict(seeds=(1, 2, 3), max_strain=EPS, calibrate=CAL, figures=False, jobs=1,
                             calibration_budget=4, max_mechanisms=2), **kw})


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    """A study with a hidden friction (a path) and one without (no path), each with its plan made before it ran."""
    root = tmp_path_factory.mktemp("budget")
    out = {}
    for key, hidden in (("friction", 0.45), ("none", None)):
        rng = np.random.default_rng(4300 if hidden else 4301)
        model = M.get("interparticle_friction").apply(BASE, {"mu": hidden}, M.Context()) if hidden else BASE
        folder = write_measured(root / "m" / key, measured_tests(model, DEFS, rng))
        plan = B.study_budget(Study(load_measured(folder), BASE, root / "o" / key, options()))
        study = run_study(folder, BASE, root / "o" / key, options(), log=lambda *a: None, simulate=fake_run_specs)
        out[key] = (plan, study)
    return out


@pytest.mark.parametrize("key", ["friction", "none"])
def test_the_simulations_a_study_ran_are_the_planned_ones(studies, key):
    plan, study = studies[key]
    ran = study.simulations.record()
    expected = B.path_counts(study)
    assert (len(study.path) > 0) == (key == "friction")
    for g in B.GROUPS:
        assert ran[g]["requested"] == expected[g], (g, ran[g], expected[g])
        lo, hi = plan.counts[g]
        assert lo <= ran[g]["requested"] <= hi, (g, ran[g], plan.counts[g])
    assert ran["total"]["failed"] == 0
    assert ran["matching"]["requested"] > 0 and ran["signatures"]["requested"] > 0
    res = study.res
    assert res["simulations"] == ran and res["plan"]["counts"]["baseline"] == [12, 12]
    assert res["complete"] is True and res["stopped_after"] is None


def test_the_friction_paths_counts_by_hand(studies):
    """The hidden friction's path by hand: 4 tests × 3 seeds baseline; (6 candidates + the density
    nuisance) × 4 tests × 2 signature seeds; the winner's calibration 4 evaluations × 2 tests × 2
    seeds; its held-out runs 2 tests × 3 seeds (one set more where the residual step added one)."""
    _, study = studies["friction"]
    ran = study.simulations.record()
    assert study.path[0]["mechanisms"] == ["interparticle_friction"]
    assert ran["baseline"]["requested"] == 12
    assert ran["signatures"]["requested"] == (len(study.options.mechanisms) + 1) * 4 * 2
    extra = [len(c["calibration"]["parameters"]) for c in study.path[1:] + study.rejected]
    assert ran["calibration"]["requested"] == 16 + sum(4 * 2 * 2 for _ in extra)
    assert ran["held-out"]["requested"] == 6 * len(study.path)


def test_the_plan_counts_the_runner_ups_calibration_by_hand(tmp_path):
    """With one mechanism allowed, the most a study calibrates is the winner and, where the curves
    do not confirm it (joint.first_set), the runner-up in its place: 2 calibrations × 4
    evaluations (calibration_budget) × 2 calibration tests × 2 calibration seeds = 32; held out
    once: 2 tests × 3 seeds = 6."""
    folder = write_measured(tmp_path / "m", measured_tests(BASE, DEFS, np.random.default_rng(4301)))
    p = B.study_budget(Study(load_measured(folder), BASE, tmp_path / "o", options(max_mechanisms=1)))
    assert p.counts["calibration"] == [0, 2 * 4 * 2 * 2] and p.counts["held-out"] == [0, 2 * 3]


@pytest.mark.parametrize("p0", [50e3, 400e3])
def test_shear_steps_at_one_inertial_number_by_hand(p0):
    """At inertial number I the rate is I / (d50 √(ρ/p′0)), so the shear stage lasts
    ε_end d50 √(ρ/p′0) / (I Δt) steps: the planner's count, and the engine's stage budget."""
    I, eps = 1e-3, 0.05
    spec = RunSpec(name="x", sample=Sample(n=300, p0=p0, mu_prep=0.1),
                   stages=(Compress(), Equilibrate(), Drained(inertial_number=I, eps_a_end=eps)))
    plan = build_plan(spec)
    d50, rho = spec.grading.d50 * spec.grading.scale, spec.material.density
    by_hand = round(eps * d50 * math.sqrt(rho / p0) / (I * plan.dt))
    a, b = B.COMPRESS_STEPS
    assert plan.stages[2].budget == by_hand
    assert B.run_steps(spec) == by_hand + round(a * 300 ** b) + B.EQUILIBRATE_STEPS
    assert B.run_steps(spec, compression_reused=True) == by_hand + B.EQUILIBRATE_STEPS


def test_inertial_number_sets_each_tests_rate(tmp_path):
    folder = write_measured(tmp_path / "m", measured_tests(BASE, DEFS, np.random.default_rng(3)))
    study = Study(load_measured(folder), BASE, tmp_path / "o", options(inertial_number=1e-3))
    rates = {}
    for t in study.tests:
        spec = study.spec_for_test(BASE, t, 1, "base")
        g = spec.grading
        assert math.isclose(spec.stages[2].rate, rate_for_inertial_number(1e-3, g.d50_dem, spec.material.density, t.p0_kPa * 1e3))
        rates[t.p0_kPa] = spec.stages[2].rate
    assert math.isclose(rates[400.0] / rates[50.0], math.sqrt(8.0))
    plain = Study(load_measured(folder), BASE, tmp_path / "o", options())
    assert {plain.spec_for_test(BASE, t, 1, "base").stages[2].rate for t in plain.tests} == {0.5}
    with pytest.raises(SpecError, match="inertial_number"):
        options(inertial_number=0.5).resolved()
    with pytest.raises(SpecError, match="not both"):
        options(inertial_number=1e-3, rate=0.1).resolved()


def test_cli_plan_prints_the_budget_and_runs_nothing(tmp_path):
    folder = write_measured(tmp_path / "m", measured_tests(BASE, DEFS, np.random.default_rng(5)))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "lammps_triax", "diagnose", str(folder), "--baseline",
                        str(ROOT / "programs" / "diagnose" / "kfs_thesis.toml"), "--out", str(out),
                        "--calibrate", *CAL, "--inertial-number", "1e-3", "--plan"],
                       capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "| baseline | 12 |" in r.stdout and "Estimated wall time" in r.stdout
    assert not (out / "runs").exists()
    bad = subprocess.run([sys.executable, "-m", "lammps_triax", "diagnose", str(folder), "--baseline",
                          str(ROOT / "programs" / "diagnose" / "kfs_thesis.toml"), "--out", str(out),
                          "--inertial-number", "0.5", "--plan"], capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert bad.returncode != 0 and len(bad.stderr.strip().splitlines()) == 1 and "inertial_number" in bad.stderr


@pytest.mark.parametrize("stop", ["baseline", "ranking"])
def test_a_partial_diagnosis_runs_what_it_says_and_says_so(tmp_path, stop):
    """--stop-after: the baseline (and, after the ranking, the signatures) and nothing more, as
    planned; diagnosis.json and report.md say the diagnosis is partial; the targets' 'after' is
    the baseline's (nothing calibrated)."""
    rng = np.random.default_rng(4300)
    model = M.get("interparticle_friction").apply(BASE, {"mu": 0.45}, M.Context())
    folder = write_measured(tmp_path / "m", measured_tests(model, DEFS, rng))
    o = options(stop_after=stop)
    plan = B.study_budget(Study(load_measured(folder), BASE, tmp_path / "o", o))
    study = run_study(folder, BASE, tmp_path / "o", o, log=lambda *a: None, simulate=fake_run_specs)
    ran = study.simulations.record()
    assert ran["calibration"]["requested"] == ran["held-out"]["requested"] == 0
    assert (ran["signatures"]["requested"] > 0) == (stop == "ranking")
    so, n_t = study.options, len(study.tests)
    p0s = {t.p0_kPa for t in study.tests}
    limits = 0 if so.limit_p_kPa is None or so.limit_p_kPa in p0s else 2   # the limits' two frictions
    by_hand = {"matching": (len(p0s) * len(so.mu_grid) + limits) * len(so.matching_seeds),
               "baseline": n_t * len(so.seeds),
               "signatures": (len(so.mechanisms) + 1) * n_t * len(so.signature_seeds) if stop == "ranking" else 0,
               "calibration": 0, "held-out": 0}
    for g in B.GROUPS:
        assert ran[g]["requested"] == by_hand[g] and plan.counts[g][0] <= ran[g]["requested"] <= plan.counts[g][1]
    res = study.res
    assert res["complete"] is False and res["stopped_after"] == stop
    assert (res["ranking"] is None) == (stop == "baseline")
    if stop == "ranking":
        assert res["cause"] == "interparticle_friction"     # the hidden friction is named, nothing fitted
    assert res["gain"] is None and res["calibration"] is None
    phi = [x for x in res["targets"] if x["feature"] == "phi_peak_deg"]
    assert phi and all(x["after"] == x["before"] for x in phi)
    report = (tmp_path / "o" / "report.md").read_text()
    assert f"Partial diagnosis: stopped after the {stop}" in report
    # both calibration tests are at 50 kPa and the rough-contact exponents (m, and its packing slope s)
    # are candidates: said up front, for each of them and for nothing else
    assert "stiffness_exponent" in study.options.mechanisms and len({d[2] for d in DEFS if d[0] in CAL}) == 1
    assert [c.split(":")[0] for c in res["cautions"]] == ["stiffness_exponent", "packing_stiffness_exponent"]
    assert report.index("**Cautions**") < report.index("## ") and res["cautions"][0] in report
    # a trend over a group of tests (n of E01 over p'0) is named by the group's size, not by its ids joined
    ids = [t.id for t in study.tests]
    trend = {"test": "+".join(ids), "feature": "n_E01", "measured": 0.7, "simulated": 0.2, "seed_sd": 0.01, "z": 50.0}
    write_report(study, {**res, "discrepancies": [trend, *res["discrepancies"]]}, tmp_path / "r.md", [])
    rows = (tmp_path / "r.md").read_text()
    assert f"| {len(ids)} drained tests ({ids[0]} … {ids[-1]}) | n_E01 |" in rows and trend["test"] not in rows
    with pytest.raises(SpecError, match="stop_after"):
        options(stop_after="signatures").resolved()


def test_run_seconds_are_the_stages_a_run_ran_itself(tmp_path):
    """Simulation seconds of a run folder: its stages' wall times, without a stage 1 copied from
    another run; nothing for a folder without a record."""
    import json
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "run.json").write_text(json.dumps({"stages": [{"wall_s": 30.0}, {"wall_s": 2.5}, {"wall_s": 60.0}]}))
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "run.json").write_text(json.dumps({"stages": [{"wall_s": 30.0}, {"wall_s": 2.5}, {"wall_s": 60.0}],
                                                         "first_stage_from": {"folder": "../a", "used": True}}))
    assert B.run_seconds(tmp_path / "a") == 92.5
    assert B.run_seconds(tmp_path / "b") == 62.5
    assert B.run_seconds(tmp_path / "none") == 0.0
    c = B.Counts()
    c.add("baseline", "complete", B.run_seconds(tmp_path / "a"))
    c.add("baseline", "reused", B.run_seconds(tmp_path / "b"))
    r = c.record()
    assert r["baseline"]["run_s"] == r["total"]["run_s"] == 155.0 and r["baseline"]["requested"] == 2


def test_cli_says_a_diagnosis_is_partial(monkeypatch, capsys, tmp_path):
    """``lammps-triax diagnose --stop-after baseline`` passes the option on and its last line says partial."""
    import lammps_triax.cli.diagnose as cli_diagnose
    from lammps_triax.cli import main
    seen = {}

    def fake(measured, baseline, out, opts):
        seen["stop"] = opts.stop_after
        return {"cause": None, "gain": None, "stopped_after": opts.stop_after}
    monkeypatch.setattr(cli_diagnose, "diagnose", fake)
    assert main(["diagnose", str(tmp_path), "--baseline", str(tmp_path / "b.toml"), "--out", str(tmp_path / "o"),
                 "--stop-after", "baseline"]) == 0
    assert seen["stop"] == "baseline" and "partial (stopped after the baseline)" in capsys.readouterr().out
    assert main(["diagnose", str(tmp_path), "--baseline", str(tmp_path / "b.toml"), "--out", str(tmp_path / "o")]) == 0
    assert seen["stop"] is None and "partial" not in capsys.readouterr().out


KFSDB = ROOT.parent / "shared" / "kfsdb"


@pytest.mark.skipif(not (KFSDB / "tests.csv").exists(), reason="KFS database not found")
def test_plan_cautions_a_pressure_exponent_calibrated_at_one_pressure(tmp_path):
    """The rough-contact exponent m acts only through (p′0/p_ref)^m: calibration tests all at one
    p′0 (the lab's tests.csv says TMD8, TMD13 and TMD23 are all at 200 kPa) fit it as a stiffness
    level, which the plan says before anything runs; calibration tests at 50, 200 and 400 kPa, or
    no pressure-only candidate, give no caution."""
    import pandas as pd
    lab = pd.read_csv(KFSDB / "tests.csv").set_index("test_id")["p0_nominal_kPa"]

    def plan(cal, mechs):
        r = subprocess.run([sys.executable, "-m", "lammps_triax", "diagnose", str(KFSDB), "--baseline",
                            str(ROOT / "programs" / "diagnose" / "kfs_full.toml"), "--out", str(tmp_path / "out"),
                            "--tests", "TMD8", "TMD11", "TMD13", "TMD15", "TMD23", "--calibrate", *cal,
                            "--mechanisms", *mechs, "--inertial-number", "1e-3", "--plan"],
                           capture_output=True, text=True, cwd=tmp_path, timeout=600)
        assert r.returncode == 0, r.stderr
        return [ln for ln in r.stdout.splitlines() if ln.startswith("Caution:")]

    one = ["TMD8", "TMD13", "TMD23"]
    assert lab[one].nunique() == 1
    lines = plan(one, ["interparticle_friction", "stiffness_exponent"])
    assert len(lines) == 1 and "stiffness_exponent" in lines[0] and f"p′0 = {lab['TMD8']:g} kPa" in lines[0]
    spread = ["TMD11", "TMD15", "TMD23"]
    assert lab[spread].nunique() == 3
    assert plan(spread, ["interparticle_friction", "stiffness_exponent"]) == []
    assert plan(one, ["interparticle_friction", "contact_stiffness"]) == []
    assert not (tmp_path / "out" / "runs").exists()
