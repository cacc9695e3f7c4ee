"""Tests that hide an effect (the set-up, its measured verdicts and limits: tests/hidden_cases.py),
the first half of the CI cases: the no-effect control, interparticle friction and contact stiffness
(the lab's two gaps, strength and stiffness), and, in the slow suite, the mechanisms CI has no room
for and friction and stiffness hidden together.  The other half: test_hidden_effect_contact_law.py.
"""
from __future__ import annotations

from pathlib import Path

import pytest
from hidden_cases import (CANDIDATES, EPS, FILES, GRID, MIN_GAIN, PAIR_KNOWN, PAIRS, PROGRAM, SLOW, cases,  # noqa: F401 (cases: the fixture)
                          check_case, constant_answer_check, held_out_check, options)
from verdicts import verdict_set

HERE = FILES[Path(__file__).name]


def test_held_out_check_has_two_branches():
    """The per-test check on made-up entries: a miss beyond the noise must shrink; a test already
    met may move within the noise, not beyond it.  Standard errors 0.03 and 0.04 give a noise of
    2·√(0.03² + 0.04²) = 0.10, written here as a number, not with the code's formula."""
    def entry(before, after):
        return {"error_before": before, "error_after": after, "error_before_se": 0.03, "error_after_se": 0.04}
    for e, expected in ((entry(0.30, 0.10), (True, True)),
                        (entry(0.30, 0.31), (True, False)),       # a miss that got worse
                        (entry(0.11, 0.105), (True, True)),       # just beyond the noise: must improve, did
                        (entry(0.09, 0.18), (False, True)),       # met, moved within the noise
                        (entry(0.09, 0.20), (False, False))):     # met, got worse beyond it
        must_improve, holds, noise = held_out_check(e)
        assert (must_improve, holds) == expected, (e, must_improve, holds)
        assert noise == pytest.approx(0.10, rel=1e-12)


def test_no_effect_control(cases):
    check_case(cases, None)


def test_cli_diagnose_reproduces_the_control(cases, tmp_path):
    """``lammps-triax diagnose`` on the control's data with the same settings: the same decision,
    and every run is found in the shared runs folder (nothing is simulated again)."""
    import json
    import subprocess
    import sys
    _, study = cases.get(None)
    prog = tmp_path / "hid.toml"
    prog.write_text(PROGRAM)
    runs = cases.runs
    before = sorted(p.name for p in runs.iterdir())
    o = options(figures=False)
    cmd = [sys.executable, "-m", "lammps_triax", "diagnose", str(cases.root / "measured" / "none"), "--baseline",
           str(prog), "--out", str(tmp_path / "out"), "--runs-dir", str(runs), "--seeds", *map(str, o.seeds),
           "--signature-seeds", *map(str, o.signature_seeds), "--calibration-seeds", *map(str, o.calibration_seeds),
           "--max-strain", str(EPS), "--mu-grid", *map(str, GRID), "--mu-resolution", str(o.mu_resolution),
           "--measured-scatter", str(o.measured_scatter), "--lab-noise-kPa", str(o.lab_noise_kPa), "--calibrate", *o.calibrate, "--maxiter", str(o.maxiter),
           "--matching-seeds", *map(str, o.matching_seeds), "--mechanisms", *CANDIDATES,
           "--calibration-budget", str(o.calibration_budget), "--max-mechanisms", str(o.max_mechanisms), "--no-figures"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "cause: None" in out.stdout
    res = json.loads((tmp_path / "out" / "diagnosis.json").read_text())
    assert res["ranking"]["chi2_total"] == pytest.approx(study.res["ranking"]["chi2_total"], rel=1e-9)
    assert sorted(p.name for p in runs.iterdir()) == before


@pytest.mark.parametrize("hidden", [h for h in HERE if h is not None])
def test_hidden_mechanism_is_found(cases, hidden):
    check_case(cases, hidden)
    if hidden == "interparticle_friction":        # the case that draws its figures (options: CI[0])
        out = cases.root / "out" / "interparticle_friction"
        assert (out / "diagnosis.json").exists() and (out / "report.md").exists()
        assert (out / "figures" / "ranking.png").exists() and (out / "figures" / "gain.png").exists()


@pytest.mark.slow
@pytest.mark.parametrize("hidden", SLOW)
def test_hidden_mechanism_is_found_slow(cases, hidden):
    check_case(cases, hidden)


def test_constant_answer_is_rejected(cases):
    """Mutation check on this file's cases (hidden_cases.constant_answer_check)."""
    constant_answer_check(cases, HERE)


@pytest.mark.slow
@pytest.mark.xfail(reason=PAIR_KNOWN, strict=False)
@pytest.mark.parametrize("hidden", sorted(PAIRS))
def test_two_hidden_mechanisms_are_found(cases, hidden):
    """Two mechanisms hidden at once: the ranking names one, the re-ranked residual of its
    calibration adds the other, the joint calibration keeps both, and the held-out gain is at
    least half of the error."""
    value, study = cases.get(hidden)
    res = study.res
    problems = verdict_set(res, set(PAIRS[hidden]), MIN_GAIN)
    assert not problems, f"hidden {value}: " + "; ".join(problems) + f" (path {res['combinations']})"
