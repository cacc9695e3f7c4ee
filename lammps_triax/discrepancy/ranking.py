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

**A switch that turns another candidate's physics on** (``switched``: cohesion's DMT contact is
the Hertz contact at the study's reference pressure plus adhesion, ``Mechanism.signature_over``)
is fitted as what it is, the parent's switch-on plus its own parameters,

    d = S_p u_p + S_m dtheta + noise,   u_p = the parent's probe step (one switch-on),

so its score counts the parent's part too (a hidden DMT contact is mostly its Hertz part).  It
is significant only where both hold: its own parameters add to the parent's switch-on,
``P(chi2_k >= |W(d - S_p u_p)|^2 - chi2_res,m) < alpha / M``, and the data take the parent at
its switch-on, not at another amount of it: the coefficient of ``S_p`` equal to ``u_p``
against it free, by the F test ``P(F_{1,n-k-1} >= (chi2_res,m - chi2_free) / (chi2_free /
(n - k - 1))) >= alpha`` (the free fit's residual per degree of freedom as the noise, so that
the curvature of a strong, nearly linear signal does not count as a wrong switch-on).  A
hidden Hertz contact at another reference pressure (a switch-on of another size, which the
child's parameters would otherwise absorb) fails the second test and stays the parent's.
"""
from __future__ import annotations

import dataclasses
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
    #: a switch fitted with its parent's switch-on (module docstring): the parent, and the
    #: p-value of the parent's coefficient at its switch-on against it free (None otherwise)
    switched_on: str | None = None
    p_switch: float | None = None

    def switch_refused(self, alpha: float) -> bool:
        """Whether the data reject the parent's switch-on that this switch's fit assumes."""
        return self.p_switch is not None and self.p_switch < alpha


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


def minus_switch_on(dw: np.ndarray, sw_parent: np.ndarray, step: float) -> np.ndarray:
    """The discrepancy left once the parent is switched on (module docstring): d − S_p u_p,
    whitened like ``dw``; one place for the ranking and the forward selection."""
    return dw - step * sw_parent.ravel()


def _switched_fit(name: str, dw: np.ndarray, sw: np.ndarray, sw_parent: np.ndarray, parent: tuple[str, float],
                  chi2_d: float) -> MechanismFit:
    """The fit of a switch with its parent's switch-on (module docstring): score and reduction
    against the baseline's chi2_d, p_value of its own parameters over the switch-on alone,
    p_switch of the switch-on's size against a free coefficient of the parent's signature."""
    on = minus_switch_on(dw, sw_parent, parent[1])
    f = _fit(name, on, sw, float(on @ on))
    both = np.column_stack([sw_parent, sw])
    theta, *_ = np.linalg.lstsq(both, dw, rcond=None)
    chi2_free = float((dw - both @ theta) @ (dw - both @ theta))
    dof = len(dw) - int(np.linalg.matrix_rank(both))
    red = max(chi2_d - f.chi2_residual, 0.0)
    # F test: the free fit's residual per degree of freedom scales the noise, so a signal far
    # above it (a model that is only nearly linear in its parameters) is not refused its switch
    # for a curvature the free coefficient absorbs
    if dof > 0 and chi2_free > 0:
        p_switch = float(stats.f.sf(max(f.chi2_residual - chi2_free, 0.0) / (chi2_free / dof), 1, dof))
    else:
        p_switch = 1.0 if f.chi2_residual <= chi2_free else 0.0
    return dataclasses.replace(f, chi2_reduction=red, score=red / chi2_d if chi2_d > 0 else 0.0,
                               switched_on=parent[0], p_switch=p_switch)


def rank_mechanisms(d: Sequence[float] | np.ndarray | pd.Series,
                    signatures: Mapping[str, np.ndarray | pd.Series | pd.DataFrame],
                    cov: np.ndarray | None = None, alpha: float = 0.05,
                    ambiguity_chi2: float = 4.0,
                    feature_names: Sequence[str] | None = None,
                    switched: Mapping[str, tuple[str, float]] | None = None) -> RankingResult:
    """Fit every candidate signature to the discrepancy d and rank them (module docstring).

    ``d`` and the signatures are in noise units. If ``d`` is a Series, its index names the
    features and Series/DataFrame signatures are aligned to it. Features where d or any
    signature is not finite are dropped (for all candidates alike). ``cov`` is the noise
    covariance of d in noise units (identity by default; give it for correlated features).
    ``switched``: candidate -> (parent candidate, the parent's switch-on step u_p) for a switch
    that turns its parent's physics on as well (module docstring).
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
    switched = {m: v for m, v in (switched or {}).items() if m in mats and v[0] in mats and v[0] != m}
    sw = {m: whiten(a[ok]) for m, a in mats.items()}
    fits = [_switched_fit(m, dw, sw[m], sw[switched[m][0]], switched[m], chi2_d) if m in switched
            else _fit(m, dw, sw[m], chi2_d) for m in mats]
    n_m = len(fits)
    significant = p_noise <= alpha
    for f in fits:
        f.significant = significant and f.p_value < alpha / n_m and not f.switch_refused(alpha)
    fits.sort(key=lambda f: f.score, reverse=True)
    sig = [f for f in fits if f.significant]
    explained = bool(sig)
    best = fits[0]
    lead = sig[0] if explained else best
    # a switch whose parent's switch-on the data reject is no alternative to the lead
    others = [f for f in fits if f is not lead and not f.switch_refused(alpha)]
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
                f"+- {np.array2string(w.delta_theta_se, precision=3)}"
                + (f", with {w.switched_on} switched on" if w.switched_on else "") + ")")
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
