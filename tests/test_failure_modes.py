"""docs/failure_modes.md is the table the tests' @failure_mode markers give (tests/failure_modes.py)."""
from failure_modes import TABLE, collect, render


def test_failure_mode_table_is_up_to_date():
    assert len(collect()) >= 20, "the failure-mode markers were not found"
    assert TABLE.read_text() == render(), "docs/failure_modes.md is stale: run python3 tests/failure_modes.py"
