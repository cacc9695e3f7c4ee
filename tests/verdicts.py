"""The answer-key check of a diagnosis of data that hide one mechanism (or none): shared by the
LAMMPS hidden-effect tests and the fake-simulator study tests."""


def verdict(res: dict, hidden, min_gain: float, require_lower95: bool = False) -> list[str]:
    """What is wrong with a diagnosis, given the answer key ``hidden`` (None: nothing hidden);
    empty: it passes.  The gain: its weighted mean (diagnosis.json ``gain.mean``) at least
    ``min_gain``; with ``require_lower95`` also its 95 % lower bound above 0."""
    rk = res["ranking"]
    if hidden is None:
        problems = []
        if res["cause"] is not None:
            problems.append(f"named {res['cause']} although nothing was hidden")
        if not rk["decision"].startswith("no significant discrepancy"):
            problems.append(f"decision {rk['decision']!r} instead of 'no significant discrepancy'")
        return problems
    if res["cause"] != hidden:
        return [f"named {res['cause']!r} instead of {hidden!r} ({rk['decision']})"]
    problems = []
    if rk["runner_up"] in (None, hidden):
        problems.append(f"no proper runner-up ({rk['runner_up']})")
    if not 0.0 < rk["scores"][hidden] <= 1.0:
        problems.append(f"score {rk['scores'][hidden]} outside (0, 1]")
    g = res["gain"]
    if g is None or not g["mean"] >= min_gain:
        problems.append(f"held-out gain {None if g is None else g['mean']} below {min_gain}")
    if require_lower95 and g is not None and not g["lower95"] > 0:
        problems.append(f"held-out gain's 95 % lower bound {g['lower95']} not above 0")
    return problems


def constant_answer_passes(computed: dict, const: str, min_gain: float, require_lower95: bool = False) -> set:
    """Mutation check: the cases (hidden -> (value, study)) whose verdict a ranking that always
    names ``const`` would pass (each study re-ranked with it, then restored)."""
    import dataclasses

    from lammps_triax.discrepancy.ranking import rank_mechanisms

    def ranker(d, sig, **kw):
        r = rank_mechanisms(d, sig, **kw)
        return dataclasses.replace(r, winner=const, runner_up=r.best if r.best != const else r.runner_up,
                                   decision=f"{const} (constant answer)")
    passed = set()
    for hidden, (_, study) in computed.items():
        honest = (study.ranking, study.selection)
        try:
            r = study.rank(ranker)
        finally:
            study.ranking, study.selection = honest
        mutated = dict(study.res, cause=r.winner, ranking=dict(study.res["ranking"], winner=r.winner,
                                                                runner_up=r.runner_up, decision=r.decision))
        if not verdict(mutated, hidden, min_gain, require_lower95):
            passed.add(hidden)
    return passed


def verdict_set(res: dict, hidden: set, min_gain: float) -> list[str]:
    """What is wrong with a diagnosis of data hiding several mechanisms ``hidden``: the ranking's
    cause one of them, the model (the last set the re-ranked residuals kept) exactly them, and the held-out gain (``gain.mean``) reach ``min_gain``;
    empty: it passes."""
    problems = []
    if res["cause"] not in hidden:
        problems.append(f"named {res['cause']!r}, not one of {sorted(hidden)}")
    if {m["name"] for m in res.get("mechanisms") or []} != hidden:
        problems.append(f"calibrated {[m['name'] for m in res.get('mechanisms') or []]} instead of {sorted(hidden)}")
    g = res["gain"]
    if g is None or not g["mean"] >= min_gain:
        problems.append(f"held-out gain {None if g is None else g['mean']} below {min_gain}")
    return problems
