"""Forward selection of several mechanisms by BIC (lammps_triax.discrepancy.selection), on linear
models where the truth is known: d = Σ S_m θ_m + unit Gaussian noise, the hidden set and its
parameters drawn inside each test from a seeded generator."""
import math

import numpy as np
import pandas as pd
import pytest

from lammps_triax.discrepancy.selection import forward_select
from lammps_triax.model.validation import SpecError

N = 60
NAMES = ("friction", "rolling", "stiffness", "hertz", "cohesion", "damping")


def signatures(rng, n=N):
    """Six correlated candidate columns (a shared part plus each its own)."""
    common = rng.normal(size=n)
    return {m: pd.Series(0.5 * common + rng.normal(size=n), index=[f"f{i}" for i in range(n)]) for m in NAMES}


@pytest.mark.parametrize("seed", range(6))
def test_two_hidden_mechanisms_are_both_selected(seed):
    rng = np.random.default_rng(1000 + seed)
    sig = signatures(rng)
    hidden = tuple(rng.choice(NAMES, size=2, replace=False))
    theta = rng.uniform(1.0, 2.0, size=2) * rng.choice([-1, 1], size=2)
    d = sum(t * sig[m] for t, m in zip(theta, hidden)) + rng.normal(size=N)
    res = forward_select(d, sig)
    assert set(res.selected) == set(hidden), res.describe()
    for t, m in zip(theta, hidden):       # the joint fit recovers the parameters within 4 se
        assert abs(res.final.delta_theta[m][0] - t) < 4 * res.final.delta_theta_se[m][0]
    assert res.final.chi2 < res.chi2_total
    # every step tried every candidate left, and the table lists each combination once
    assert len(res.table()) == sum(len(s.tried) for s in res.steps)
    assert res.steps[0].delta_bic < 0 and res.steps[1].delta_bic < 0


def test_noise_alone_rarely_adds_a_mechanism_and_one_effect_adds_one():
    """False-positive rate over many noise draws: at most 7 % (the extended criterion's prior term
    brings it to about 3 % with 6 candidates; plain BIC, without it, about 20 %)."""
    rng = np.random.default_rng(2000)
    false_pos, plain_false_pos, exact_one = 0, 0, 0
    draws = 300
    for _ in range(draws):
        sig = signatures(rng)
        noise = pd.Series(rng.normal(size=N), index=sig[NAMES[0]].index)
        res = forward_select(noise, sig)
        false_pos += bool(res.selected)
        best = res.steps[0].tried[0]
        plain_false_pos += res.chi2_total - best.chi2 > math.log(N)
        one = NAMES[int(rng.integers(len(NAMES)))]
        res1 = forward_select(noise + 1.5 * sig[one], sig)
        exact_one += res1.selected == (one,)
        if res1.selected == (one,):   # the second step tried the five others and stopped
            assert res1.steps[-1].added is None and res1.steps[-1].delta_bic >= 0 and len(res1.steps[-1].tried) == 5
    assert false_pos / draws <= 0.07, false_pos
    assert plain_false_pos / draws >= 0.12       # the multiplicity the prior term corrects for is real
    assert exact_one / draws >= 0.9, exact_one


def test_start_set_is_kept_and_indistinguishable_candidates_are_reported():
    rng = np.random.default_rng(7)
    sig = signatures(rng)
    sig["twin"] = sig["friction"] + 1e-3 * rng.normal(size=N)     # same signature, other name
    d = 1.5 * sig["friction"] + 1.2 * sig["hertz"] + rng.normal(size=N)
    res = forward_select(d, sig, start=("hertz",))
    assert res.selected[0] == "hertz" and len(res.selected) == 2
    step = res.steps[0]
    assert step.added in ("friction", "twin") and set(step.not_separable) >= {"friction", "twin"}
    assert res.ambiguous and "not separable" in res.describe()


def test_correlated_noise_is_whitened():
    """With a strong common-mode noise, the covariance must be given: then the common mode is not
    mistaken for a mechanism whose signature resembles it."""
    rng = np.random.default_rng(11)
    n = 40
    sig = {"uniform": pd.Series(np.ones(n)), "other": pd.Series(rng.normal(size=n))}
    cov = np.eye(n) + 4.0 * np.ones((n, n))                    # common-mode noise of σ 2
    d = pd.Series(np.linalg.cholesky(cov) @ rng.normal(size=n))
    assert "uniform" in forward_select(d, sig).selected          # naive: the offset looks real
    assert "uniform" not in forward_select(d, sig, cov=cov).selected


def test_bad_inputs_are_one_line_errors():
    with pytest.raises(SpecError, match="no candidate"):
        forward_select(pd.Series([1.0]), {})
    with pytest.raises(SpecError, match="start mechanisms"):
        forward_select(pd.Series([1.0, 2.0]), {"a": pd.Series([1.0, 0.0])}, start=("b",))
    with pytest.raises(ValueError, match="does not match"):
        forward_select(np.ones(3), {"a": np.ones(4)})


def test_a_switch_enters_a_set_without_its_parent_with_the_parents_switch_on():
    """A switch (cohesion: the Hertz contact plus adhesion) added to a set without its parent
    brings the parent's switch-on u_h S_hertz with it.  Data made of that switch-on plus adhesion
    (a hidden DMT contact) are then credited to cohesion, where the plain column loses them to
    Hertz; data with the adhesion alone (no switch-on in them) are not, where the plain column
    takes them.  With the parent already in the set, nothing changes."""
    draws, dmt_sw, dmt_plain, adh_sw, adh_plain, same = 40, 0, 0, 0, 0, 0
    for k in range(draws):
        rng = np.random.default_rng(3000 + k)
        sig = signatures(rng)
        u = rng.uniform(2.0, 3.0)
        coh = rng.uniform(0.5, 1.0) * rng.choice([-1, 1])
        base = rng.uniform(1.0, 2.0) * sig["friction"] + rng.normal(size=N)
        switched = {"cohesion": ("hertz", u)}
        dmt = base + u * sig["hertz"] + coh * sig["cohesion"]
        adh = base + coh * sig["cohesion"]

        def adds_cohesion(d, **kw):
            return "cohesion" in forward_select(d, sig, start=("friction",), max_mechanisms=2, **kw).selected
        dmt_sw += adds_cohesion(dmt, switched=switched)
        dmt_plain += adds_cohesion(dmt)
        adh_sw += adds_cohesion(adh, switched=switched)
        adh_plain += adds_cohesion(adh)
        with_parent = forward_select(dmt, sig, start=("hertz",), switched=switched)
        plain = forward_select(dmt, sig, start=("hertz",))
        same += with_parent.selected == plain.selected and with_parent.final.chi2 == plain.final.chi2
    # measured on these draws: 39, 0, 0, 37 and 40 of 40
    assert dmt_sw >= 0.9 * draws and dmt_plain <= 0.1 * draws, (dmt_sw, dmt_plain)
    assert adh_sw <= 0.1 * draws and adh_plain >= 0.8 * draws, (adh_sw, adh_plain)
    assert same == draws
