"""Rank candidate mechanisms by how much of a lab-vs-simulation discrepancy they explain.

Inputs, all in noise units (each feature divided by its noise sigma, e.g. the scatter over
simulation seeds; for a difference of one lab test and a seed mean use
``sigma_d^2 = sigma_lab^2 + sigma_seed^2 / n_seeds``):

* the discrepancy ``d = (f_measured - f_simulated) / sigma`` (n features);
* per candidate mechanism m a signature ``S_m`` (n x k_m): the change of the feature vector
  per unit change of the mechanism's k_m parameters, also divided by sigma
  (:func:`two_point_signature` makes a column from two runs).

Model: ``d = S_m dtheta + noise``, noise ~ N(0, C) (C = identity unless ``cov`` is given).
With the whitening ``W = L^-1``, ``C = L L^T``, the weighted least-squares fit is

    dtheta_m = argmin |W (d - S_m dtheta)|^2,   chi2_res,m = |W (d - S_m dtheta_m)|^2,

and the score is the explained fraction ``score_m = 1 - chi2_res,m / chi2_d`` with
``chi2_d = |W d|^2``.  dtheta_m is the parameter change to apply to the *simulation* to
move it towards the lab.

Decisions (significance level ``alpha``):

1. no significant discrepancy when ``P(chi2_n >= chi2_d) > alpha``: |d|^2 is what noise
   alone would give for n features;
2. otherwise mechanism m is significant when its chi2 reduction
   ``dchi2_m = chi2_d - chi2_res,m`` has ``P(chi2_{k_m} >= dchi2_m) < alpha / M``
   (likelihood-ratio test of dtheta = 0, Bonferroni over the M candidates). If none is,
   the discrepancy is real but not explained by any candidate;
3. the winner is the significant mechanism with the highest score; the result is
   flagged ambiguous when the runner-up's residual chi2 is within ``ambiguity_chi2`` of it.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats


@dataclass
class MechanismFit:
    """Least-squares fit of one mechanism's signature to the discrepancy."""

    name: str
    delta_theta: np.ndarray        # parameter change(s), length k
    delta_theta_se: np.ndarray     # standard errors, sqrt(diag((S^T C^-1 S)^-1))
    chi2_residual: float           # |W (d - S dtheta)|^2
    chi2_reduction: float          # chi2_d - chi2_residual
    dof: int                       # k (rank of the signature)
    score: float                   # explained fraction 1 - chi2_residual / chi2_d
    p_value: float                 # P(chi2_k >= chi2_reduction): chance that noise explains as much
    p_residual: float              # P(chi2_{n-k} >= chi2_residual): goodness of fit of the rest
    significant: bool = False


@dataclass
class RankingResult:
    """Outcome of :func:`rank_mechanisms`; ``fits`` is sorted by score, best first."""

    winner: str | None             # None when no significant discrepancy or none explains it
    runner_up: str | None
    best: str | None               # highest score, significant or not
    scores: dict[str, float]
    delta_theta: dict[str, np.ndarray]
    fits: list[MechanismFit]
    chi2_total: float
    n_features: int
    p_noise: float                 # P(chi2_n >= chi2_total)
    significant: bool              # discrepancy larger than noise
    explained: bool                # some mechanism's chi2 reduction is significant
    ambiguous: bool
    decision: str
    features: list[str] = field(default_factory=list)
    dropped_features: list[str] = field(default_factory=list)


def as_matrix(s: np.ndarray | pd.Series | pd.DataFrame, names: list[str] | None,
               n: int) -> np.ndarray:
    if isinstance(s, (pd.Series, pd.DataFrame)) and names is not None:
        s = s.reindex(names)
    a = np.asarray(s, dtype=float)
    a = a.reshape(-1, 1) if a.ndim == 1 else a
    if a.ndim != 2 or a.shape[0] != n:
        raise ValueError(f"signature of shape {a.shape} does not match {n} features")
    return a


def _fit(name: str, dw: np.ndarray, sw: np.ndarray, chi2_d: float) -> MechanismFit:
    theta, *_ = np.linalg.lstsq(sw, dw, rcond=None)
    r = dw - sw @ theta
    chi2_res = float(r @ r)
    k = int(np.linalg.matrix_rank(sw)) if sw.size else 0
    se = np.sqrt(np.diag(np.linalg.pinv(sw.T @ sw)))
    red = max(chi2_d - chi2_res, 0.0)
    n = len(dw)
    return MechanismFit(
        name=name, delta_theta=theta, delta_theta_se=se, chi2_residual=chi2_res,
        chi2_reduction=red, dof=k, score=red / chi2_d if chi2_d > 0 else 0.0,
        p_value=float(stats.chi2.sf(red, k)) if k > 0 else 1.0,
        p_residual=float(stats.chi2.sf(chi2_res, n - k)) if n > k else float("nan"))


def rank_mechanisms(d: Sequence[float] | np.ndarray | pd.Series,
                    signatures: Mapping[str, np.ndarray | pd.Series | pd.DataFrame],
                    cov: np.ndarray | None = None, alpha: float = 0.05,
                    ambiguity_chi2: float = 4.0,
                    feature_names: Sequence[str] | None = None) -> RankingResult:
    """Fit every candidate signature to the discrepancy d and rank them (module docstring).

    ``d`` and the signatures are in noise units. If ``d`` is a Series, its index names the
    features and Series/DataFrame signatures are aligned to it. Features where d or any
    signature is not finite are dropped (for all candidates alike). ``cov`` is the noise
    covariance of d in noise units (identity by default; give it for correlated features).
    """
    if not signatures:
        raise ValueError("no candidate mechanisms")
    names = list(d.index) if isinstance(d, pd.Series) else \
        (list(feature_names) if feature_names is not None else None)
    dv = np.asarray(d, dtype=float)
    n_all = len(dv)
    mats = {m: as_matrix(s, names, n_all) for m, s in signatures.items()}
    ok = np.isfinite(dv) & np.all([np.all(np.isfinite(a), axis=1) for a in mats.values()], axis=0)
    labels = names or [str(i) for i in range(n_all)]
    dropped = [labels[i] for i in np.flatnonzero(~ok)]
    dv = dv[ok]
    n = len(dv)
    if n == 0:
        raise ValueError("no feature with a finite discrepancy and signature")
    chol = None if cov is None else np.linalg.cholesky(np.asarray(cov, dtype=float)[np.ix_(ok, ok)])

    def whiten(a: np.ndarray) -> np.ndarray:
        return a if chol is None else np.linalg.solve(chol, a)

    dw = whiten(dv)
    chi2_d = float(dw @ dw)
    p_noise = float(stats.chi2.sf(chi2_d, n))
    fits = [_fit(m, dw, whiten(a[ok]), chi2_d) for m, a in mats.items()]
    n_m = len(fits)
    significant = p_noise <= alpha
    for f in fits:
        f.significant = significant and f.p_value < alpha / n_m
    fits.sort(key=lambda f: f.score, reverse=True)
    sig = [f for f in fits if f.significant]
    explained = bool(sig)
    best = fits[0]
    lead = sig[0] if explained else best
    others = [f for f in fits if f is not lead]
    runner = others[0] if others else None
    ambiguous = explained and runner is not None and \
        runner.chi2_residual - lead.chi2_residual < ambiguity_chi2
    winner = lead.name if explained else None
    if not significant:
        text = (f"no significant discrepancy: chi2 = {chi2_d:.1f} for {n} features "
                f"(p = {p_noise:.3g} > {alpha}); best candidate {best.name} not claimed")
    elif not explained:
        text = (f"significant discrepancy (chi2 = {chi2_d:.1f}, n = {n}, p = {p_noise:.3g}) "
                f"not explained by any candidate: best {best.name} explains "
                f"{100 * best.score:.0f} % (p = {best.p_value:.3g} >= {alpha}/{n_m})")
    else:
        w = lead
        text = (f"{w.name} explains {100 * w.score:.0f} % of the discrepancy "
                f"(chi2 {chi2_d:.1f} -> {w.chi2_residual:.1f}, n = {n}; "
                f"dtheta = {np.array2string(w.delta_theta, precision=3)} "
                f"+- {np.array2string(w.delta_theta_se, precision=3)})")
        if runner is not None:
            text += f"; runner-up {runner.name} {100 * runner.score:.0f} %"
        if ambiguous:
            text += (f"; ambiguous: residual chi2 differs by "
                     f"{runner.chi2_residual - w.chi2_residual:.1f} < {ambiguity_chi2}")
        if np.isfinite(w.p_residual) and w.p_residual < alpha:
            text += f"; a significant residual remains (p = {w.p_residual:.3g})"
    return RankingResult(
        winner=winner, runner_up=runner.name if runner is not None else None, best=best.name,
        scores={f.name: f.score for f in fits}, delta_theta={f.name: f.delta_theta for f in fits},
        fits=fits, chi2_total=chi2_d, n_features=n, p_noise=p_noise, significant=significant,
        explained=explained, ambiguous=bool(ambiguous), decision=text,
        features=[labels[i] for i in np.flatnonzero(ok)], dropped_features=dropped)


# ----------------------------------------------------------------------------- building inputs
def noise_sigma(seed_features: pd.DataFrame) -> pd.Series:
    """Noise sigma of every feature from repeated runs (one row per seed, one column per
    feature): the sample standard deviation ``sqrt(sum (f_i - f_mean)^2 / (n_seeds - 1))``."""
    if len(seed_features) < 2:
        raise ValueError("need at least 2 seeds for a scatter")
    return seed_features.std(axis=0, ddof=1)


def discrepancy_vector(measured: Mapping[str, float], simulated: Mapping[str, float],
                       sigma: Mapping[str, float],
                       names: Sequence[str] | None = None) -> pd.Series:
    """``d_i = (measured_i - simulated_i) / sigma_i`` over ``names`` (default: keys of sigma)."""
    keys = list(names) if names is not None else list(sigma.keys())
    return pd.Series({k: (float(measured[k]) - float(simulated[k])) / float(sigma[k])
                      for k in keys}, dtype=float)


def two_point_signature(f_a: Mapping[str, float], f_b: Mapping[str, float], theta_a: float,
                        theta_b: float, sigma: Mapping[str, float],
                        names: Sequence[str] | None = None) -> pd.Series:
    """Signature column from two runs at parameter values theta_a, theta_b:
    ``s_i = (f_b,i - f_a,i) / ((theta_b - theta_a) sigma_i)`` (features per unit parameter)."""
    if theta_b == theta_a:
        raise ValueError("the two parameter values must differ")
    keys = list(names) if names is not None else list(sigma.keys())
    return pd.Series({k: (float(f_b[k]) - float(f_a[k])) / ((theta_b - theta_a) * float(sigma[k]))
                      for k in keys}, dtype=float)
