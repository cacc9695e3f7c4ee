"""The held-out gain (lammps_triax/discrepancy/gain.py): weighted by each test's uncertainty, with
a bootstrap interval over the seeds.  Synthetic per-seed errors with the truth hidden in the
generator; the study's curve path against curves.model_error; the study's use of it is in
tests/test_study_fake.py."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fake_simulator import shear_curve
from lammps_triax.discrepancy import gain as GN
from lammps_triax.discrepancy.curves import model_error
from lammps_triax.discrepancy.gain import HeldOutTest, SeedMeanError, held_out_gain
from lammps_triax.model.specs import Compress, Drained, Equilibrate, Output, RunSpec, Sample

SEEDS = (1, 2, 3, 4)
BASE = RunSpec(name="fake", sample=Sample(n=200), stages=(Compress(), Equilibrate(), Drained(rate=0.5, eps_a_end=0.04)),
               output=Output(history_every=100))


def test_case(tid, before, after, seeds=SEEDS) -> HeldOutTest:
    return HeldOutTest(tid, SeedMeanError.from_seed_errors(seeds, before), SeedMeanError.from_seed_errors(seeds, after))


test_case.__test__ = False      # a helper, not a test


def issue_case() -> list[HeldOutTest]:
    """Issue 18 item 3: two informative held-out tests gaining +45 % and +46 % with a small seed
    scatter, and a loose undrained test that liquefies in some seeds and not in others (its error
    0.3 to 0.95 before, 0.9 to 1.8 after): the plain ratio says −54 %."""
    return [test_case("TMD-a", [0.195, 0.21, 0.19, 0.205], [0.105, 0.115, 0.11, 0.11]),
            test_case("TMD-b", [0.245, 0.26, 0.24, 0.255], [0.13, 0.14, 0.135, 0.135]),
            test_case("TMU-loose", [0.30, 0.95, 0.45, 0.70], [0.90, 1.60, 1.20, 1.80])]


def test_a_loose_scattering_test_no_longer_turns_two_gains_into_a_loss():
    h = held_out_gain(issue_case())
    per = h.per_test
    assert per["TMD-a"]["gain"] == pytest.approx(0.45) and per["TMD-b"]["gain"] == pytest.approx(0.46)
    assert per["TMU-loose"]["gain"] < -1
    assert h.unweighted == pytest.approx(1 - 1.62 / 1.05) and h.unweighted < -0.5      # the former definition
    assert h.mean > 0.3 and h.lower95 > 0, (h.mean, h.lower95, h.upper95)
    assert h.lower95 <= h.mean <= h.upper95 and 0 < h.se < 0.1
    assert per["TMU-loose"]["weight"] < 0.05 and sum(v["weight"] for v in per.values()) == pytest.approx(1)
    # the floor: the two precise tests (σ below 0.05) weigh the same, their plain mean dominates
    assert per["TMD-a"]["weight"] == pytest.approx(per["TMD-b"]["weight"])
    # ... and the loose test's disagreement is reported, not hidden
    assert h.heterogeneity["df"] == 2 and h.heterogeneity["p"] < 0.01 and h.heterogeneity["I2"] > 0.5
    # the check fails against the unweighted formula: weights ∝ b give 1 − Σa/Σb
    b = [per[t]["error_before"] for t in per]
    a = [per[t]["error_after"] for t in per]
    assert GN.weighted_gain(b, a, b) == pytest.approx(h.unweighted, abs=1e-12)
    assert not GN.weighted_gain(b, a, b) > 0.3
    print(f"\nissue case: weighted {h.mean:.3f} [{h.lower95:.3f}, {h.upper95:.3f}] se {h.se:.3f}; "
          f"unweighted {h.unweighted:.3f}; weights " + ", ".join(f"{k} {v['weight']:.3f}" for k, v in per.items()))


def test_alike_tests_give_the_unweighted_gain():
    """Same error before and the same seed scatter on both sides: equal weights, and the weighted
    mean of the per-test gains is then the plain ratio (to rounding)."""
    dev_b = np.array([0.01, -0.02, 0.015, -0.005])
    dev_a = np.array([-0.01, 0.012, 0.004, -0.006])
    tests = [test_case(f"T{i}", 0.3 + dev_b, a + dev_a) for i, a in enumerate((0.12, 0.2, 0.25, 0.33))]
    h = held_out_gain(tests, n_boot=200)
    assert {round(v["weight"], 12) for v in h.per_test.values()} == {0.25}
    assert h.mean == pytest.approx(h.unweighted, abs=1e-9)
    # identical tests: every definition gives the test's own gain
    same = held_out_gain([test_case(f"S{i}", 0.3 + dev_b, 0.2 + dev_a) for i in range(3)], n_boot=200)
    assert same.mean == pytest.approx(same.unweighted, abs=1e-9) == pytest.approx(1 - 0.2 / 0.3, abs=1e-9)
    assert same.heterogeneity["Q"] == pytest.approx(0, abs=1e-18) and same.heterogeneity["I2"] == 0


def synthetic_draw(rng: np.random.Generator, n: int = 4):
    """Six held-out tests with hidden per-test gains g0 (their error after = (1 − g0) × before in
    expectation), seed scatter 5 to 30 % of the error, before and after correlated through the
    seed's packing, one test bimodal (liquefies or not); returns the tests and the g0."""
    tests, truth = [], []
    for t, r in enumerate((0.05, 0.1, 0.2, 0.3, 0.1, 0.05)):
        b0, g0 = rng.uniform(0.15, 0.4), rng.uniform(0.1, 0.6)
        common = rng.standard_normal(n) * r * b0 if t < 5 else rng.choice([-1.0, 1.0], n) * 0.5 * b0
        eb = b0 + common + rng.standard_normal(n) * 0.3 * r * b0
        ea = (1 - g0) * (b0 + 0.7 * common) + rng.standard_normal(n) * 0.5 * r * b0
        tests.append(test_case(f"T{t}", eb, ea, tuple(range(1, n + 1))))
        truth.append(g0)
    return tests, np.array(truth)


def test_the_interval_covers_the_hidden_gain():
    """95 % interval against the hidden truth (the weighted mean of the g0 at the estimate's
    weights: what the interval is for) in 150 draws of 4 seeds."""
    rng = np.random.default_rng(2027)
    hits, widths, draws = 0, [], 150
    for d in range(draws):
        tests, g0 = synthetic_draw(rng)
        h = held_out_gain(tests, n_boot=400, seed=d)
        truth = sum(h.per_test[t.id]["weight"] * g for t, g in zip(tests, g0))
        hits += h.lower95 <= truth <= h.upper95
        widths.append(h.upper95 - h.lower95)
    print(f"\ncoverage {hits}/{draws} = {hits / draws:.2f}, mean width {np.mean(widths):.3f}")
    assert hits / draws >= 0.9
    assert np.mean(widths) < 0.3            # an interval, not the whole range


def test_the_interval_is_reproducible():
    a, b = held_out_gain(issue_case()), held_out_gain(issue_case())
    assert a.summary() == b.summary() and np.array_equal(a.replicates, b.replicates)
    assert a.n_bootstrap == GN.N_BOOTSTRAP == len(a.replicates)
    other = held_out_gain(issue_case(), seed=GN.BOOTSTRAP_SEED + 1)
    assert other.mean == a.mean and (other.lower95, other.upper95) != (a.lower95, a.upper95)
    # a test's draws come from its own stream: adding a test leaves the others' replicates as they were
    more = issue_case() + [test_case("extra", [0.3, 0.31, 0.29, 0.3], [0.2, 0.21, 0.2, 0.19])]
    assert np.array_equal(GN.bootstrap_gains(more)[:, :3], GN.bootstrap_gains(issue_case()))


def test_a_kept_baseline_gains_exactly_nothing():
    same = [test_case(t.id, [t.before(c) for c in np.eye(4, dtype=int)], [t.before(c) for c in np.eye(4, dtype=int)])
            for t in issue_case()]
    h = held_out_gain(same, n_boot=300)
    assert (h.mean, h.lower95, h.upper95, h.se, h.unweighted) == (0.0, 0.0, 0.0, 0.0, 0.0)


def test_missing_runs():
    """A test without any after run is left out (weight 0, listed); one with a single after seed
    counts as the least certain test."""
    tests = issue_case()[:2] + [HeldOutTest("none", SeedMeanError.from_seed_errors(SEEDS, [0.3, 0.31, 0.29, 0.3]),
                                            SeedMeanError.from_seed_errors((), []))]
    h = held_out_gain(tests, n_boot=200)
    assert h.excluded == ["none"] and h.per_test["none"]["weight"] == 0 and np.isfinite(h.mean)
    one = issue_case() + [HeldOutTest("one", SeedMeanError.from_seed_errors(SEEDS, [0.3, 0.31, 0.29, 0.3]),
                                      SeedMeanError.from_seed_errors((2,), [0.1]))]
    h = held_out_gain(one, n_boot=200)
    w = {k: v["weight"] for k, v in h.per_test.items()}
    assert w["one"] == pytest.approx(w["TMU-loose"]) and not h.per_test["one"]["paired"]


def test_curve_path_matches_model_error():
    """SeedMeanError.from_curves: counts 1, 1, … is curves.model_error's error, its jackknife the
    same se; a count of 2 is the curve counted twice; each distinct draw computed once."""
    def curve(seed, mu=0.2):
        return shear_curve(dataclasses.replace(BASE, sample=dataclasses.replace(BASE.sample, p0=400e3, mu_prep=mu,
                                                                                   seed=seed)), "drained", 0.04)[0]
    curves = [curve(s) for s in (1, 2, 3)]
    lab = curve(9, 0.15)
    side = SeedMeanError.from_curves((1, 2, 3), curves, lab, "drained")
    e, se = model_error(curves, lab, "drained")
    assert side.error() == pytest.approx(e, rel=1e-12) and side.jackknife_se() == pytest.approx(se, rel=1e-12)
    assert side((2, 1, 0)) == pytest.approx(model_error([curves[0], curves[0], curves[1]], lab, "drained")[0], rel=1e-12)
    counts = GN._counts(np.random.default_rng(0), 3, 500)
    vals = side.errors_of(counts)
    assert len(vals) == 500 and len(side._cache) <= 10 + 3 + 1


def test_cli_prints_the_interval(monkeypatch, capsys, tmp_path):
    """``lammps-triax diagnose``'s last line: the weighted gain with its 95 % interval (– without a cause)."""
    import lammps_triax.cli.diagnose as cli_diagnose
    from lammps_triax.cli import main
    summary = held_out_gain(issue_case(), n_boot=200).summary()
    for gain, line in ((summary, f"held-out gain: {100 * summary['mean']:.0f} % (95 % "
                                 f"{100 * summary['lower95']:.0f} … {100 * summary['upper95']:.0f} %)"),
                       (None, "held-out gain: –")):
        monkeypatch.setattr(cli_diagnose, "diagnose", lambda *a, **k: {"cause": "x", "gain": gain})
        assert main(["diagnose", str(tmp_path), "--baseline", str(tmp_path / "b.toml"), "--out", str(tmp_path / "o")]) == 0
        assert line in capsys.readouterr().out
