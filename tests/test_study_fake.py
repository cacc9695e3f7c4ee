"""The diagnosis study's logic in seconds: LAMMPS replaced by the closed-form fake of
``fake_simulator.py`` (injected with ``run_study(..., simulate=...)``).

A mechanism is hidden in the "measured" data at a parameter drawn inside the test from a seeded
generator; the study, given the baseline without it, must name it, calibrate it near the hidden
value and gain at least half of the held-out curve error back; the no-effect control must name
nothing.  A ranking that always names the same mechanism must fail these checks.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from verdicts import constant_answer_passes, verdict as check_verdict

from fake_simulator import fake_run_specs, measured_tests
from lammps_triax.discrepancy import mechanisms as M
from lammps_triax.discrepancy.checks import validate_options
from lammps_triax.discrepancy.options import Options
from lammps_triax.discrepancy.study import Study, run_study
from lammps_triax.discrepancy.synthetic import write_measured
from lammps_triax.model.specs import Compress, Drained, Equilibrate, Output, RunSpec, Sample
from lammps_triax.model.validation import SpecError

EPS = 0.04
BASE = RunSpec(name="fake", sample=Sample(n=200), stages=(Compress(), Equilibrate(), Drained(rate=0.5, eps_a_end=EPS)),
               output=Output(history_every=100))
DEFS = [("SYN-dense-50", "drained", 50.0, 0.03, EPS), ("SYN-loose-50", "drained", 50.0, 0.2, EPS),
        ("SYN-dense-400", "drained", 400.0, 0.03, EPS), ("SYN-loose-400", "drained", 400.0, 0.2, EPS),
        ("SYN-U-200", "undrained", 200.0, 0.1, EPS)]
CAL = ["SYN-dense-50", "SYN-loose-50"]
#: hidden parameter: (name, low, high, log-uniform), drawn with a generator seeded in the test
DRAWS = {"interparticle_friction": ("mu", 0.40, 0.50, False),
         "contact_stiffness": ("Ec", 320e6, 600e6, True)}
#: how close the calibrated value must come to the hidden one (relative)
TOLERANCE = {"interparticle_friction": 0.05, "contact_stiffness": 0.15}
MIN_GAIN = 0.5


def options(**kw) -> Options:
    return Options(**{**dict(seeds=(1, 2, 3), maxiter=6, max_strain=EPS, calibrate=CAL, figures=False, jobs=1), **kw})


def draw(name: str, rng: np.random.Generator) -> float:
    _, lo, hi, log = DRAWS[name]
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))) if log else rng.uniform(lo, hi))


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    """Each case (hidden mechanism or None) computed once: (hidden value, study)."""
    root = tmp_path_factory.mktemp("fake_study")
    done: dict = {}

    def get(hidden):
        if hidden not in done:
            rng = np.random.default_rng(4100 + sorted(DRAWS).index(hidden) if hidden else 4099)
            model, value = BASE, None
            if hidden is not None:
                value = draw(hidden, rng)
                model = M.get(hidden).apply(BASE, {DRAWS[hidden][0]: value}, M.Context())
            key = hidden or "none"
            folder = write_measured(root / "measured" / key, measured_tests(model, DEFS, rng))
            study = run_study(folder, BASE, root / "out" / key, options(figures=hidden == "interparticle_friction"),
                              log=lambda *a: None, simulate=fake_run_specs)
            done[hidden] = (value, study)
        return done[hidden]
    return get


def verdict(res: dict, hidden) -> list[str]:
    return check_verdict(res, hidden, MIN_GAIN, require_lower95=True)


@pytest.mark.parametrize("hidden", sorted(DRAWS))
def test_hidden_mechanism_is_named_calibrated_and_gains(cases, hidden):
    value, study = cases(hidden)
    res = study.res
    problems = verdict(res, hidden)
    assert not problems, f"hidden {hidden} = {value}: " + "; ".join(problems)
    cal = res["calibration"]
    fitted = cal["fitted"][DRAWS[hidden][0]]
    assert fitted == pytest.approx(value, rel=TOLERANCE[hidden]), f"fitted {fitted} for hidden {value}"
    assert cal["objective_after"] < cal["objective_before"]
    assert set(res["held_out_tests"]) == {d[0] for d in DEFS} - set(CAL)
    for tid, v in res["held_out"]["per_test"].items():
        assert v["error_after"] < v["error_before"], tid
    # the run table holds every purpose of the study, the held-out runs for every held-out test and seed
    assert {"base", "sig-density", "after", cal["best_tag"]} <= set(study.table.purposes())
    assert len(study.table.rows("after")) == len(res["held_out_tests"]) * len(study.options.seeds)
    # the forward selection starts from the named cause, and reports every combination it tried
    sel = res["ranking"]["selection"]
    assert sel["selected"][0] == hidden and sel["steps"] and all(s["tried"] for s in sel["steps"])
    # one mechanism hidden: exactly one selected, calibrated alone, the only combination on the path
    assert sel["selected"] == [hidden] and cal["mechanisms"] == [hidden]
    assert [m["name"] for m in res["mechanisms"]] == [hidden]
    assert [c["mechanisms"] for c in res["combinations"] if c["on_forward_path"]] == [[hidden]]
    assert res["combinations"][0]["held_out_error"][0] == pytest.approx(res["error_after"])
    assert res["ranking"]["chi2_shares"][0]["share"] >= res["ranking"]["chi2_shares"][-1]["share"]


def test_no_effect_control(cases):
    _, study = cases(None)
    res = study.res
    assert not verdict(res, None), verdict(res, None)
    assert res["calibration"] is None and res["gain"] is None
    assert res["ranking"]["chi2_total"] < 2 * res["ranking"]["n_features"]
    assert "selection" not in res["ranking"]        # nothing named, nothing to add to


def test_gain_is_weighted_with_an_interval(cases):
    """diagnosis.json's gain (lammps_triax/discrepancy/gain.py): the weighted mean with its bootstrap
    se and 95 % interval above 0 for the hidden friction, the unweighted ratio beside it, a weight
    per held-out test; report.md shows the interval; the same runs give the same interval."""
    import json

    from lammps_triax.discrepancy.gain import held_out_gain, HeldOutTest
    _, study = cases("interparticle_friction")
    res = json.loads((study.out / "diagnosis.json").read_text())
    g = res["gain"]
    assert set(g) >= {"mean", "se", "lower95", "upper95", "weighting", "unweighted", "n_bootstrap"}
    assert 0 < g["lower95"] <= g["mean"] <= g["upper95"] <= 1 and g["se"] > 0 and g["n_bootstrap"] == 2000
    per = res["held_out"]["per_test"]
    assert sum(v["weight"] for v in per.values()) == pytest.approx(1) and all(v["paired"] for v in per.values())
    assert g["mean"] == pytest.approx(sum(v["weight"] * v["gain"] for v in per.values()), rel=1e-9)
    assert g["unweighted"] == pytest.approx(1 - res["error_after"] / res["error_before"], rel=1e-9)
    for tid, v in per.items():          # the per-test errors are the study's model_error
        t = study.by_id(tid)
        assert (v["error_before"], v["error_after"]) == pytest.approx((study.error("base", t)[0],
                                                                        study.error("after", t)[0]), rel=1e-12)
    again = held_out_gain([HeldOutTest(t, study.seed_mean_error("base", study.by_id(t)),
                                       study.seed_mean_error("after", study.by_id(t))) for t in per])
    assert (again.mean, again.lower95, again.upper95) == (g["mean"], g["lower95"], g["upper95"])
    md = (study.out / "report.md").read_text()
    assert f"{100 * g['lower95']:.0f} % … {100 * g['upper95']:.0f} %" in md and "all, unweighted" in md
    assert "| weight |" in md
    h = g["heterogeneity"]
    assert h["df"] == len(per) - 1 and (h["p"] < 0.05) == ("per-test gains disagree" in md)


def test_outputs_are_written(cases):
    _, study = cases("interparticle_friction")
    out = study.out
    assert (out / "diagnosis.json").is_file() and (out / "report.md").is_file()
    assert "**Cause:** interparticle_friction" in (out / "report.md").read_text()
    assert {"ranking.png", "gain.png", "calibration.png"} <= {p.name for p in (out / "figures").glob("*.png")}
    assert not list(out.glob("*.tmp*"))           # atomic writes leave no temporaries


def test_constant_answer_is_rejected(cases):
    """Mutation check: a ranking that always names the same mechanism fails the checks above for
    every case but (at most) the one whose answer it is, and always for the control."""
    computed = {h: cases(h) for h in (None, *sorted(DRAWS))}
    for const in ("interparticle_friction", "contact_stiffness", "hertz_mindlin"):
        passed = constant_answer_passes(computed, const, MIN_GAIN, require_lower95=True)
        assert None not in passed and len(passed) <= 1, (const, passed)


def test_study_state_is_set_in_init(tmp_path):
    """Every attribute a step sets exists from the start (no getattr defaults), and bad input is a SpecError."""
    folder = write_measured(tmp_path / "m", measured_tests(BASE, DEFS[:2], np.random.default_rng(1)))
    from lammps_triax.discrepancy.measured import load_measured
    lab = load_measured(folder)
    study = Study(lab, BASE, tmp_path / "out", options(calibrate=["SYN-dense-50"]), simulate=fake_run_specs)
    before = set(vars(study))
    study.match_densities()
    study.baseline()
    study.signatures()
    study.rank()
    assert set(vars(study)) == before
    with pytest.raises(SpecError, match="calibration tests"):
        Study(lab, BASE, tmp_path / "out", options(calibrate=["NOPE"]), simulate=fake_run_specs)
    with pytest.raises(SpecError, match="two seeds"):
        Study(lab, BASE, tmp_path / "out", dataclasses.replace(options(), seeds=(1,)), simulate=fake_run_specs)


def test_measured_data_errors_are_one_line(tmp_path):
    """An unknown test id or a folder without data: a LabDataError / LabDataMissing naming it, and
    a SpecError through the input checks (the CLI prints it as one line)."""
    from lammps_triax.discrepancy.checks import load_tests
    from lammps_triax.discrepancy.measured import load_measured
    from lammps_triax.lab.kfsdb import LabDataError, LabDataMissing
    folder = write_measured(tmp_path / "m", measured_tests(BASE, DEFS[:1], np.random.default_rng(1)))
    with pytest.raises(LabDataError, match="NOPE"):
        load_measured(folder, ["NOPE"])
    with pytest.raises(SpecError, match="test id 'NOPE' unknown"):
        load_tests(folder, ["NOPE"])
    (tmp_path / "dat").mkdir()
    (tmp_path / "dat" / "TMD1.dat").write_text("")
    with pytest.raises(LabDataError, match="no .dat file for TMD2"):
        load_measured(tmp_path / "dat", ["TMD2"])
    with pytest.raises(LabDataMissing):
        load_measured(tmp_path / "empty")


def prepared_study(tmp_path, model, rng):
    """A study of data from ``model`` (the fake simulator), its densities matched and its baseline
    run: (the study, the measured folder)."""
    folder = write_measured(tmp_path / "measured", measured_tests(model, DEFS, rng))
    opts = options(figures=False)
    study = Study(validate_options(folder, BASE, tmp_path / "out", opts), BASE, tmp_path / "out", opts,
                  log=lambda *a: None, simulate=fake_run_specs)
    study.match_densities()
    study.baseline()
    return study, folder


def test_a_calibration_worse_than_its_start_keeps_the_baseline(tmp_path, monkeypatch):
    """Never worse than the start on its own objective: when no evaluation beats the baseline's
    calibration error, the baseline stands, the held-out gain is 0 and the report says so."""
    study, _ = prepared_study(tmp_path, BASE, np.random.default_rng(4242))
    honest = study.error

    def worse(purpose, t, seeds=None):        # every calibration evaluation 0.1 worse than the baseline
        e, se = honest(purpose, t, seeds)
        b, _ = honest("base", t, seeds)
        return (b + 0.1, se) if purpose.startswith("cal") else (e, se)
    monkeypatch.setattr(study, "error", worse)
    cal = study.calibrate("interparticle_friction")
    assert cal["kept_baseline"] and cal["objective_after"] == cal["objective_before"]
    assert all(e["objective"] > cal["objective_before"] for e in cal["evaluations"])
    monkeypatch.setattr(study, "error", honest)
    g = study.held_out()
    assert g["gain"]["mean"] == 0.0 and g["gain"]["lower95"] == g["gain"]["upper95"] == 0.0 and all(v["error_after"] == v["error_before"] for v in g["per_test"].values())


def test_a_winner_the_curves_do_not_confirm_gives_way_to_the_runner_up(tmp_path, monkeypatch):
    """The ranking is linear; its winner's calibration is the check.  Where no value the winner is
    tried at beats the baseline (here every evaluation of the winner's, purposes cal<i>, made 0.1
    worse than the baseline), the ranking's runner-up is calibrated in its place (alt-cal<i>, the
    honest errors) and becomes the cause; the winner is listed as not confirmed, the report says
    so, and the simulations counted are those of the path taken."""
    from lammps_triax.discrepancy import budget as B
    from lammps_triax.discrepancy.joint import NOT_CONFIRMED
    from lammps_triax.discrepancy.report import diagnosis, write_report
    rng = np.random.default_rng(4100 + sorted(DRAWS).index("interparticle_friction"))
    model = M.get("interparticle_friction").apply(BASE, {"mu": draw("interparticle_friction", rng)}, M.Context())
    study, folder = prepared_study(tmp_path, model, rng)
    opts = options(figures=False)
    study.signatures()
    r = study.rank()
    runner_up = next(f for f in r.fits if f.name == r.runner_up)
    assert r.winner == "interparticle_friction" and runner_up.significant
    honest = study.error

    def worse(purpose, t, seeds=None):        # the winner's evaluations: worse than the baseline
        e, se = honest(purpose, t, seeds)
        return (honest("base", t, seeds)[0] + 0.1, se) if purpose.startswith("cal") else (e, se)
    monkeypatch.setattr(study, "error", worse)
    study.calibrate_path()
    assert [x["mechanisms"] for x in study.rejected] == [[r.winner]] and study.rejected[0]["reason"] == NOT_CONFIRMED
    assert study.rejected[0]["calibration"]["kept_baseline"]
    first = study.path[0]["calibration"]
    assert study.path[0]["mechanisms"][0] == r.runner_up and not first["kept_baseline"]
    assert all(e["tag"].startswith("alt-cal") for e in first["evaluations"])
    monkeypatch.setattr(study, "error", honest)
    study.held_out()
    res = diagnosis(study)
    assert res["cause"] == r.runner_up and res["ranking"]["winner"] == r.winner
    assert any(c["mechanisms"] == [r.winner] and c["reason"] == NOT_CONFIRMED and c["chi2"] is not None
               for c in res["combinations"])
    ran = study.simulations.record()
    assert ran["calibration"]["requested"] == B.path_counts(study)["calibration"] > 0
    plan = B.study_budget(Study(validate_options(folder, BASE, tmp_path / "plan", opts), BASE, tmp_path / "plan", opts))
    for g in B.GROUPS:                        # the plan's range holds the path with the runner-up's calibration
        assert plan.counts[g][0] <= ran[g]["requested"] <= plan.counts[g][1], (g, ran[g], plan.counts[g])
    write_report(study, res, tmp_path / "report.md", [])
    assert f"**Not confirmed:** {r.winner}" in (tmp_path / "report.md").read_text()


def test_gp_calibration_in_the_study_finds_the_hidden_friction(tmp_path):
    """--calibration gp: the surrogate fits the hidden friction on the calibration tests within its
    budget, never worse than the start, with an interval covering its result and no bound flag."""
    rng = np.random.default_rng(4343)
    value = draw("interparticle_friction", rng)
    model = M.get("interparticle_friction").apply(BASE, {"mu": value}, M.Context())
    folder = write_measured(tmp_path / "measured", measured_tests(model, DEFS, rng))
    opts = dataclasses.replace(options(figures=False), calibration="gp", calibration_budget=8)
    study = run_study(folder, BASE, tmp_path / "out", opts, log=lambda *a: None, simulate=fake_run_specs)
    cal = study.res["calibration"]
    assert study.res["cause"] == "interparticle_friction" and cal["method"].startswith("gp_calibration")
    assert len(cal["evaluations"]) == 8
    assert cal["fitted"]["mu"] == pytest.approx(value, rel=TOLERANCE["interparticle_friction"])
    assert cal["objective_after"] <= cal["objective_before"]
    lo, hi = cal["surrogate"]["interval"]["mu"]
    assert lo <= cal["fitted"]["mu"] <= hi and not cal["surrogate"]["on_bound"]["mu"]
    assert study.res["gain"]["mean"] > 0
