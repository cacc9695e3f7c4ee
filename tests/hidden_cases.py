"""The set-up of the tests that hide an effect (tests/test_hidden_effect.py and
tests/test_hidden_effect_contact_law.py; also analysis/switch_ranking.py and
analysis/held_out_checks.py): synthetic "measured" data from the simulator with one mechanism
(or two) switched on at parameters drawn inside the test; the diagnosis, given the baseline
without it, must name that mechanism (keep both) and gain at least half of the held-out curve
error back.

Set-up (small, to fit CI): 200 spheres, periodic cell, the suite's fast isotropic compression,
drained to 4 % at 0.5 /s, two pressures (50 and 400 kPa) × two densities (μ_prep 0.03 and
0.2).  A measured test is the mean curve of three specimens (a lab specimen holds far more
grains than a DEM sample; the pipeline is told this ratio of scatters, not the mechanism) plus
measurement noise, with its relative density against the generating model's own limit void
ratios.  The pipeline matches by relative density against the baseline's limits, uses four
seeds, ranks five candidates, calibrates (GP, 8 evaluations) on the 50 kPa tests, re-ranks the
residual of the calibrated model (two mechanisms at most) and measures the gain on the 400 kPa
tests.

CI runs four hidden mechanisms and the no-effect control (``-m 'not slow'``), split over the two
files (FILES); the other mechanisms and the pair run in the slow suite (``-m slow``).  A pipeline
that always names the same mechanism must fail these checks (``constant_answer_check``, in each
file on its cases: a verdict names the answer key, so a constant answer can pass at most its own
mechanism's case, in whichever file that is).
"""
from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import FAST_COMPRESS
from verdicts import constant_answer_passes, verdict as check_verdict

from lammps_triax.discrepancy import mechanisms as M
from lammps_triax.discrepancy.options import Options
from lammps_triax.discrepancy.study import run_study
from lammps_triax.discrepancy.synthetic import Noise, TestDef, generate, write_measured
from lammps_triax.model.specs import Compress, Drained, Equilibrate, Output, RunSpec, Sample

EPS = 0.04
RATE = 0.5
P0S = (50.0, 400.0)
DENSITIES = (("dense", 0.03), ("medium", 0.2))
SPECIMENS = 3
GRID = (0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.51)
#: the suite's fast isotropic compression (conftest.FAST_COMPRESS: servo gain and cap 8 /s); the
#: compression was over half of each run's steps at the cap of 4 /s
COMPRESS = FAST_COMPRESS
CTX = M.Context(p_ref=1e3 * math.sqrt(P0S[0] * P0S[1]))      # what the pipeline uses by default
BASE = RunSpec(name="hid", sample=Sample(n=200, cloud_solid_fraction=0.35),
               stages=(Compress(**COMPRESS), Equilibrate(), Drained(rate=RATE, eps_a_end=EPS)),
               output=Output(history_every=100))
#: hidden parameters: (name, low, high, log-uniform) each; drawn with a generator seeded in the test
DRAWS = {"interparticle_friction": (("mu", 0.50, 0.62, False),),
         "contact_stiffness": (("Ec", 550e6, 800e6, True),),
         "hertz_mindlin": (("p_ref", 90e3, 220e3, True),),
         "cohesion": (("gamma", 25.0, 40.0, False),),
         # the physically relevant range, where rolling resistance stands in for grain shape
         "rolling_resistance": (("beta", 0.4, 1.0, True), ("eta", 0.6, 1.0, False)),
         "viscous_damping": (("zeta", 0.5, 0.8, False),)}
#: two mechanisms hidden at once (each drawn from its DRAWS range): the lab's two gaps, stiffness
#: and strength
PAIRS = {"contact_stiffness+interparticle_friction": ("contact_stiffness", "interparticle_friction")}
#: in CI: the mechanisms the pipeline finds (gains measured in the issue note); a contact dashpot
#: is not detectable in a quasi-static test to 4 % strain (KNOWN), and cohesion runs in the slow
#: suite (measured 2026-12-21: named at 61 % with the Hertz contact switched on, over Ec's 47 %;
#: γ 40 fitted for 29 hidden, held-out gain 0.84 [0.56, 0.92]; 6 min, which CI has no room for)
CI = ("interparticle_friction", "contact_stiffness", "hertz_mindlin", "rolling_resistance")
#: the CI cases of each test file (None: the control).  Two files, so that with ``-n 2 --dist
#: loadfile`` both workers run cases (conftest.LONGEST_FIRST starts the two first), each file with
#: its own runs folder (two processes may not compute one run folder at once: runs.lock); split
#: into halves of about equal cost (the runs' times of the last session), the control and friction
#: together, as they share their baseline and signature runs
FILES = {"test_hidden_effect.py": (None, "interparticle_friction", "contact_stiffness"),
         "test_hidden_effect_contact_law.py": ("hertz_mindlin", "rolling_resistance")}
assert sorted(c for cs in FILES.values() for c in cs if c) == sorted(CI)
#: known limits, measured (kept visible as xfail rather than dropped)
KNOWN = {"viscous_damping": "a contact dashpot (zeta 0.58) leaves a quasi-static test (I ~ 6e-4) as it is: chi2 18.8 "
                            "for 44 features, 'no significant discrepancy' (measured 2026-12-12)"}
SLOW = tuple(pytest.param(m, marks=pytest.mark.xfail(reason=KNOWN[m], strict=False)) if m in KNOWN else m
             for m in DRAWS if m not in CI)
MIN_GAIN = 0.5
#: the candidates: every runnable mechanism but the contact dashpot, which a quasi-static test
#: cannot see (KNOWN) — its signature is seed noise, which the residual step can pick up by
#: chance, and its calibration then tries ζ near 1, where the isotropic compression no longer
#: converges (measured: 2 million steps of compression at ζ = 0.93 without reaching p′0)
#: the candidates as measured on LAMMPS (the verdicts in KNOWN and the module docstring): the runnable
#: ones but the contact dashpot and the rough-contact exponent, which came later; that one is
#: tested on its own (tests/test_stiffness_exponent.py) and in the fake studies
CANDIDATES = ("interparticle_friction", "rolling_resistance", "contact_stiffness", "hertz_mindlin", "cohesion")
assert set(CANDIDATES) <= set(M.runnable())
#: the synthetic lab's measurement noise; the pipeline is told its stress resolution (lab_noise_kPa)
NOISE = Noise(q_kPa=0.3, eps_v=1e-5)


def definitions() -> list[TestDef]:
    out = []
    for i, (p0, (label, mu)) in enumerate((p, d) for p in P0S for d in DENSITIES):
        out.append(TestDef(f"SYN-{label}-{p0:g}", "drained", p0, mu, EPS,
                           tuple(100 + SPECIMENS * i + k for k in range(SPECIMENS))))
    return out


#: the residual step's largest set per case (default 2).  The hidden Ec's residual step proposed
#: Hertz-Mindlin, whose joint calibration with Ec the noise guard rejected (measured: the path stays
#: [Ec], gain 0.820 either way), and Hertz-Mindlin's proposed cohesion, rejected too; each joint
#: calibration is 32 stiff-contact runs (Hertz's: 680 of the suite's 7,000 run seconds), so in CI
#: these two cases stop at their first set.  The friction and rolling cases still re-rank their
#: residual; the joint calibration itself is tested in the fake studies (test_study_joint.py)
#: and in the slow suite's pair
MAX_MECHANISMS = {"contact_stiffness": 1, "hertz_mindlin": 1}


#: the cases whose densities are re-matched under the extended model (Options.rematch): cohesion
#: changes the packings (its KNOWN limit); the CI cases run as measured, without it
REMATCH = {"cohesion"}


def options(figures: bool, max_mechanisms: int = 2, rematch: bool = False) -> Options:
    return Options(seeds=(1, 2, 3, 4), signature_seeds=(1,), calibration_seeds=(1, 2), matching_seeds=(1, 2),
                   rematch=rematch,
                   max_strain=EPS, mu_grid=GRID, calibrate=[d.id for d in definitions() if d.p0_kPa == P0S[0]],
                   maxiter=5, calibration_budget=8, max_mechanisms=max_mechanisms, mechanisms=list(CANDIDATES),
                   measured_scatter=1 / math.sqrt(SPECIMENS), figures=figures,
                   lab_noise_kPa=NOISE.q_kPa)


def draw(name: str, rng: np.random.Generator) -> dict[str, float]:
    return {p: float(math.exp(rng.uniform(math.log(lo), math.log(hi))) if log else rng.uniform(lo, hi))
            for p, lo, hi, log in DRAWS[name]}


def seed_of(hidden) -> int:
    if hidden is None:
        return 20239
    if hidden in PAIRS:
        return 20300 + sorted(PAIRS).index(hidden)
    return 20240 + sorted(DRAWS).index(hidden)


def make_case(hidden, root: Path, runs: Path, base: RunSpec = BASE, **option_changes):
    """One case, end to end: the synthetic lab data of ``hidden`` (a mechanism, a pair of PAIRS or
    None; drawn with the case's own seed, so a case does not depend on which others ran) and the
    study of them from ``base``, with ``options`` changed by ``option_changes`` (``stop_after``, ...).
    The one set-up of these tests, ``analysis/switch_ranking.py`` and
    ``analysis/held_out_checks.py``.  Returns (the hidden values, the study)."""
    key = hidden or "none"
    rng = np.random.default_rng(seed_of(hidden))
    model, value = base, None
    if hidden is not None:
        value = {}
        for name in PAIRS.get(hidden, (hidden,)):
            value[name] = draw(name, rng)
            model = M.get(name).apply(model, value[name], CTX)
    tests = generate(model, definitions(), root / "gen" / key, rate=RATE, rng=rng,
                     noise=NOISE, limit_mus=(GRID[0], GRID[-1]), jobs=2, runs_dir=runs)
    folder = write_measured(root / "measured" / key, tests)
    opts = dataclasses.replace(options(figures=hidden == CI[0], max_mechanisms=MAX_MECHANISMS.get(hidden, 2),
                                       rematch=hidden in REMATCH), runs_dir=str(runs), **option_changes)
    return value, run_study(folder, base, root / "out" / key, opts, log=lambda *a: None)


class Cases:
    """Each case (hidden mechanism or None) of one test file computed once per session; the file's
    cases share one runs folder (``tag``: the file, a folder of its own under
    LAMMPS_TRIAX_HIDDEN_RUNS, which keeps the run folders between sessions while developing)."""

    def __init__(self, root, tag: str):
        self.root = root
        keep = os.environ.get("LAMMPS_TRIAX_HIDDEN_RUNS")
        self.runs = Path(keep) / tag if keep else root / "runs"
        self.done: dict = {}

    def get(self, hidden):
        if hidden in self.done:
            return self.done[hidden]
        t0 = time.perf_counter()
        value, study = make_case(hidden, self.root, self.runs)
        res = study.res
        g = res["gain"]
        gain = "–" if g is None else f"{g['mean']:.3f} [{g['lower95']:.3f}, {g['upper95']:.3f}] (unweighted {g['unweighted']:.3f})"
        sel = (res["ranking"] or {}).get("selection") or {}
        print(f"\nhidden {hidden or 'none'} = {value}: {res['ranking']['decision']}; selection {sel.get('description')}; "
              f"fitted {res['fitted_parameters']}; gain {gain}; "
              f"{time.perf_counter() - t0:.0f} s")
        self.done[hidden] = (value, study)
        return self.done[hidden]


@pytest.fixture(scope="module")
def cases(request, tmp_path_factory) -> Cases:
    """The cases of the requesting test file (imported there): a runs folder of its own."""
    return Cases(tmp_path_factory.mktemp("hidden"), tag=Path(request.module.__file__).stem)


def verdict(res: dict, hidden) -> list[str]:
    return check_verdict(res, hidden, MIN_GAIN)


def held_out_check(v: dict) -> tuple[bool, bool, float]:
    """The per-test held-out check, on one test's entry of ``res["held_out"]["per_test"]``: a test
    the baseline misses beyond the seeds' noise (error before > 2 se of the difference) must
    improve; one the baseline already meets (the hidden mechanism barely acts there) may not get
    worse beyond that noise.  Returns (must improve, holds, the noise)."""
    noise = 2 * math.hypot(v["error_before_se"], v["error_after_se"])
    must_improve = v["error_before"] > noise
    holds = v["error_after"] < (v["error_before"] if must_improve else v["error_before"] + noise)
    return must_improve, holds, noise


def check_case(cases, hidden):
    value, study = cases.get(hidden)
    res = study.res
    problems = verdict(res, hidden)
    assert not problems, f"hidden {hidden} = {value}: " + "; ".join(problems)
    if hidden is not None:
        cal = res["calibration"]
        assert cal["mechanism"] == hidden and len(cal["evaluations"]) >= 3
        assert all(np.isfinite(e["objective"]) for e in cal["evaluations"])
        assert cal["objective_after"] <= cal["objective_before"]
        assert set(res["held_out_tests"]) == {d.id for d in definitions() if d.p0_kPa == P0S[1]}
        for tid, v in res["held_out"]["per_test"].items():
            must_improve, holds, noise = held_out_check(v)
            assert holds, (tid, "must improve" if must_improve else "got worse", v["error_before"], v["error_after"], noise)


#: BASE as a program (the CLI test)
PROGRAM = f"""
name = "hid"
[sample]
n = 200
cloud_solid_fraction = 0.35
[output]
history_every = 100
[[stages]]
kind = "compress"
""" + "".join(f"{k} = {v!r}\n" for k, v in COMPRESS.items()) + f"""[[stages]]
kind = "equilibrate"
[[stages]]
kind = "drained"
rate = {RATE}
eps_a_end = {EPS}
"""


def constant_answer_check(cases, hiddens) -> None:
    """Mutation check on the cases ``hiddens`` of one file: replace the ranking by one that always
    names the same mechanism; the checks must then fail for every case but (at most) the one whose
    answer it is, and always for the control."""
    computed = {h: cases.get(h) for h in hiddens}
    for const in M.runnable():
        passed = constant_answer_passes(computed, const, MIN_GAIN)
        assert len(passed) <= 1, f"constant answer {const} passed for {passed}"
        assert None not in passed       # the control never accepts a named cause


#: measured 2026-12-20 (the pair's draw Ec 622 MPa, μ 0.61): Ec named, the residual of its
#: calibration adds friction (ΔBIC −983) and the joint set is kept (calibration error 0.60 → 0.13),
#: but the joint fit on the 50 kPa tests alone trades Ec against μ (3.2 GPa and 0.75): held-out
#: gain 0.26 (95 % 0.11-0.39) at 400 kPa.  Needs calibration tests at two pressures, or more
#: than 8 evaluations; 14 min of CI, so it runs in the slow suite until then
PAIR_KNOWN = "joint fit on the 50 kPa tests alone trades Ec against mu: held-out gain 0.26 (see PAIR_KNOWN's comment)"


