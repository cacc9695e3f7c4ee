"""Tests that hide an effect (the set-up, its measured verdicts and limits: tests/hidden_cases.py),
the second half of the CI cases: the contact laws, Hertz-Mindlin (a stiffness that grows with the
pressure) and rolling resistance with β and η drawn (the stand-in for grain shape).  The first
half: test_hidden_effect.py.
"""
from __future__ import annotations

from pathlib import Path

import pytest
from hidden_cases import FILES, cases, check_case, constant_answer_check  # noqa: F401 (cases: the fixture)

HERE = FILES[Path(__file__).name]


@pytest.mark.parametrize("hidden", HERE)
def test_hidden_mechanism_is_found(cases, hidden):
    check_case(cases, hidden)


def test_constant_answer_is_rejected(cases):
    """Mutation check on this file's cases (hidden_cases.constant_answer_check)."""
    constant_answer_check(cases, HERE)
