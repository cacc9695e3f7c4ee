"""Mechanism ranking on synthetic linear cases with known answers.

Every hidden mechanism in turn must be recovered (a ranking that always names the same one
fails), pure noise must give "no significant discrepancy", and a discrepancy outside the span
of all signatures must be reported as unexplained.
"""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from lammps_triax.discrepancy import (discrepancy_vector, noise_sigma, rank_mechanisms,
                                      two_point_signature)

N_FEATURES = 12
NAMES = ["rolling_resistance", "friction", "modulus", "psd_width"]


def signatures(seed: int = 0) -> dict[str, np.ndarray]:
    """Random signatures in noise units, one per candidate (fixed seed)."""
    rng = np.random.default_rng(seed)
    return {m: rng.normal(size=N_FEATURES) for m in NAMES}


def hidden_case(sig: dict[str, np.ndarray], hidden: str, rng: np.random.Generator,
                signal_chi2: float = 80.0) -> tuple[np.ndarray, float]:
    """d = s_hidden * dtheta + unit noise with |s dtheta|^2 = signal_chi2."""
    s = sig[hidden]
    dtheta = np.sqrt(signal_chi2) / np.linalg.norm(s) * rng.choice([-1.0, 1.0])
    return s * dtheta + rng.normal(size=N_FEATURES), dtheta


@pytest.mark.parametrize("hidden", NAMES)
def test_each_hidden_mechanism_is_recovered(hidden):
    sig = signatures()
    rng = np.random.default_rng(100 + NAMES.index(hidden))
    for _ in range(25):
        d, dtheta = hidden_case(sig, hidden, rng)
        r = rank_mechanisms(d, sig)
        assert r.significant and r.explained
        assert r.winner == hidden, r.decision
        assert r.runner_up != hidden and r.runner_up in NAMES
        fit = r.fits[0]
        assert fit.name == hidden and fit.score == pytest.approx(r.scores[hidden])
        assert abs(fit.delta_theta[0] - dtheta) < 4 * fit.delta_theta_se[0]
        assert r.scores[hidden] == max(r.scores.values())


def test_winners_differ_across_hidden_mechanisms():
    sig = signatures(seed=5)
    rng = np.random.default_rng(11)
    winners = {rank_mechanisms(hidden_case(sig, h, rng)[0], sig).winner for h in NAMES}
    assert winners == set(NAMES)


def test_pure_noise_gives_no_significant_discrepancy():
    sig = signatures()
    rng = np.random.default_rng(42)
    results = [rank_mechanisms(rng.normal(size=N_FEATURES), sig) for _ in range(400)]
    false_claims = np.mean([r.winner is not None for r in results])
    assert false_claims <= 0.05 + 3 * np.sqrt(0.05 * 0.95 / 400)   # alpha = 0.05, 3 sigma
    not_sig = [r for r in results if not r.significant]
    assert len(not_sig) >= 0.9 * len(results)
    r = not_sig[0]
    assert r.winner is None and r.best in NAMES
    assert "no significant discrepancy" in r.decision
    assert r.p_noise > 0.05


def test_zero_discrepancy():
    r = rank_mechanisms(np.zeros(N_FEATURES), signatures())
    assert r.winner is None and not r.significant and r.chi2_total == 0.0


def test_discrepancy_outside_all_signatures_is_unexplained():
    sig = signatures()
    basis = np.column_stack(list(sig.values()))
    rng = np.random.default_rng(7)
    v = rng.normal(size=N_FEATURES)
    v -= basis @ np.linalg.lstsq(basis, v, rcond=None)[0]          # orthogonal to every s_m
    d = 10 * v / np.linalg.norm(v)                                  # chi2 = 100, n = 12
    r = rank_mechanisms(d, sig)
    assert r.significant and not r.explained and r.winner is None
    assert max(r.scores.values()) == pytest.approx(0.0, abs=1e-12)
    assert "not explained" in r.decision


def test_multi_parameter_signature_matrix():
    rng = np.random.default_rng(3)
    sig: dict[str, np.ndarray] = {m: rng.normal(size=N_FEATURES) for m in NAMES[:3]}
    sig["contact_law"] = rng.normal(size=(N_FEATURES, 2))          # two parameters
    theta = np.array([1.5, -2.0])
    d = sig["contact_law"] @ theta + rng.normal(size=N_FEATURES)
    r = rank_mechanisms(d, sig)
    assert r.winner == "contact_law"
    fit = next(f for f in r.fits if f.name == "contact_law")
    assert fit.dof == 2 and fit.delta_theta.shape == (2,)
    assert np.all(np.abs(fit.delta_theta - theta) < 4 * fit.delta_theta_se)


def test_near_identical_signatures_are_flagged_ambiguous():
    rng = np.random.default_rng(9)
    s = rng.normal(size=N_FEATURES)
    sig = {"a": s, "b": s + 0.01 * rng.normal(size=N_FEATURES), "c": rng.normal(size=N_FEATURES)}
    r = rank_mechanisms(3 * s + rng.normal(size=N_FEATURES), sig)
    assert r.explained and r.ambiguous and {r.winner, r.runner_up} == {"a", "b"}
    assert "ambiguous" in r.decision


def test_correlated_noise_with_covariance():
    rng = np.random.default_rng(21)
    sig = signatures(seed=2)
    a = rng.normal(size=(N_FEATURES, N_FEATURES))
    cov = a @ a.T / N_FEATURES + 0.2 * np.eye(N_FEATURES)
    chol = np.linalg.cholesky(cov)
    hits, claims = 0, 0
    for k in range(40):
        h = NAMES[k % len(NAMES)]
        s = sig[h]
        amp = np.sqrt(80.0) / np.linalg.norm(np.linalg.solve(chol, s))
        r = rank_mechanisms(s * amp + chol @ rng.normal(size=N_FEATURES), sig, cov=cov)
        hits += r.winner == h
        claims += rank_mechanisms(chol @ rng.normal(size=N_FEATURES), sig, cov=cov).winner is not None
    assert hits >= 38 and claims <= 6


def test_series_alignment_and_nan_features():
    sig = signatures()
    names = [f"f{i}" for i in range(N_FEATURES)]
    rng = np.random.default_rng(1)
    d = pd.Series(sig["modulus"] * 3 + rng.normal(size=N_FEATURES), index=names)
    d.iloc[2] = np.nan
    shuffled = {m: pd.Series(v, index=names).iloc[::-1] for m, v in sig.items()}   # other order
    r = rank_mechanisms(d, shuffled)
    assert r.winner == "modulus"
    assert r.dropped_features == ["f2"] and r.n_features == N_FEATURES - 1
    assert r.features == [n for n in names if n != "f2"]


def test_input_builders():
    seeds = pd.DataFrame({"E50": [10.0, 12.0, 11.0], "phi": [33.0, 34.0, 35.0]})
    sigma = noise_sigma(seeds)
    assert sigma["E50"] == pytest.approx(1.0) and sigma["phi"] == pytest.approx(1.0)
    d = discrepancy_vector({"E50": 14.0, "phi": 36.0}, seeds.mean().to_dict(), sigma.to_dict())
    assert d.to_dict() == {"E50": pytest.approx(3.0), "phi": pytest.approx(2.0)}
    s = two_point_signature({"E50": 11.0, "phi": 34.0}, {"E50": 15.0, "phi": 34.5}, 0.1, 0.3,
                            sigma.to_dict())
    assert s.to_dict() == {"E50": pytest.approx(20.0), "phi": pytest.approx(2.5)}
    with pytest.raises(ValueError):
        two_point_signature({"E50": 1.0}, {"E50": 2.0}, 0.1, 0.1, {"E50": 1.0})
    with pytest.raises(ValueError):
        noise_sigma(seeds.iloc[:1])


def _switch_case(rng: np.random.Generator, n: int = 44) -> dict[str, np.ndarray]:
    """Signatures like the LAMMPS hidden-cohesion case's (measured: |S| 16.5 for the Hertz switch-on,
    0.63 per J/m² for adhesion over Hertz, cosine −0.28 between them): a parent switch H, its child C
    (adhesion over H), and a stiffness E that points between H and H + 25 C, so that on a hidden
    H + γC the plain ranking names E."""
    def unit(v):
        return v / np.linalg.norm(v)
    h = unit(rng.normal(size=n))
    v = rng.normal(size=n)
    c = -0.28 * h + np.sqrt(1 - 0.28 ** 2) * unit(v - (v @ h) * h)
    dmt = unit(16.5 * h + 25 * 0.63 * c)
    e = unit(0.85 * dmt + np.sqrt(1 - 0.85 ** 2) * unit(rng.normal(size=n)))
    return {"hertz": 16.5 * h, "adhesion": 0.63 * c, "stiffness": 30.0 * e, "friction": 20.0 * unit(rng.normal(size=n))}


def test_a_switch_is_ranked_with_its_parents_switch_on():
    """A child switch (DMT adhesion, which turns the Hertz contact on) is fitted as the parent's
    switch-on plus its own parameter: a hidden H + γC is named the child (the plain ranking names the
    stiffness that points between them), a parent switched on by another amount (a Hertz contact at
    another reference pressure) or the parent alone stays the parent's.  The switch-on test is at
    α = 0.05, so about one hidden child in 20 is refused it by chance: counted over 40 draws."""
    rng = np.random.default_rng(2718)
    on = {"adhesion": ("hertz", 1.0)}
    named, plain, parent = [], [], []
    for _ in range(40):
        sig = _switch_case(rng)
        gamma = rng.uniform(20.0, 35.0)
        d = sig["hertz"] + gamma * sig["adhesion"] + rng.normal(size=44)
        r = rank_mechanisms(d, sig, switched=on)
        named.append(r.winner)
        fit = next(f for f in r.fits if f.name == "adhesion")
        assert fit.switched_on == "hertz"
        if r.winner == "adhesion":
            assert abs(fit.delta_theta[0] - gamma) < 4 * fit.delta_theta_se[0]
        plain.append(rank_mechanisms(d, sig).winner)
        a = rng.choice([rng.uniform(0.5, 0.75), rng.uniform(1.3, 1.6)])
        parent += [rank_mechanisms(x * sig["hertz"] + rng.normal(size=44), sig, switched=on).winner for x in (a, 1.0)]
    assert named.count("adhesion") >= 34, named
    assert parent.count("hertz") >= 76, parent
    assert plain.count("adhesion") < 8 and plain.count("stiffness") > 20, plain   # what the switch reading mends
