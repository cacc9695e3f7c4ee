"""The answer-key check of a diagnosis of data that hide one mechanism (or none): shared by the
LAMMPS hidden-effect tests and the fake-simulator study tests."""


def verdict(res: dict, hidden, min_gain: float) -> list[str]:
    """What is wrong with a diagnosis, given the answer key ``hidden`` (None: nothing hidden);
    empty: it passes."""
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
    if res["gain"] is None or res["gain"] < min_gain:
        problems.append(f"held-out gain {res['gain']} below {min_gain}")
    return problems
