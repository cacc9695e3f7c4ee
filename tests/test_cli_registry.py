"""The command line is registered explicitly: every command module is imported by name, so a module
that fails to import makes the CLI fail loudly instead of dropping its command ("invalid choice")."""
import argparse
import importlib
import re
import sys

import pytest

import lammps_triax
import lammps_triax.cli as cli

#: every command the README documents, with the module that registers it
COMMANDS = {"run": "run", "show": "show", "plot": "plot", "export": "export", "collect": "export",
            "limits": "limits", "yade-check": "yade", "bench": "bench", "diagnose": "diagnose",
            "mechanisms": "diagnose", "report": "report"}


def _choices(ap: argparse.ArgumentParser) -> list:
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return list(sub.choices)


def test_every_command_registered_in_order():
    assert _choices(cli.build_parser()) == list(COMMANDS)


def test_every_documented_command_registered(root):
    documented = set(re.findall(r"lammps-triax ([a-z][a-z-]*)", (root / "README.md").read_text()))
    missing = sorted(documented - set(_choices(cli.build_parser())))
    assert not missing, f"documented in README.md but not registered: {missing}"
    assert documented == set(COMMANDS), sorted(documented ^ set(COMMANDS))


def test_each_command_module_has_register():
    names = sorted(set(COMMANDS.values()))
    assert sorted(m.__name__.rsplit(".", 1)[1] for m in cli.COMMANDS) == names
    for m in cli.COMMANDS:
        assert callable(m.register), m.__name__


def _reimport_cli(monkeypatch, broken: str):
    """Import lammps_triax.cli again with module ``broken`` failing to import; sys.modules and the
    package attribute come back afterwards (monkeypatch)."""
    for name in [n for n in sys.modules if n == "lammps_triax.cli" or n.startswith("lammps_triax.cli.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, broken, None)          # None in sys.modules: import raises ImportError
    monkeypatch.setattr(lammps_triax, "cli", cli)
    return importlib.import_module("lammps_triax.cli").build_parser()


@pytest.mark.parametrize("module", sorted(set(COMMANDS.values())))
def test_command_module_import_error_is_loud(monkeypatch, module):
    with pytest.raises(ImportError):
        _reimport_cli(monkeypatch, f"lammps_triax.cli.{module}")


@pytest.mark.parametrize("library", ["lammps_triax.runs.export", "lammps_triax.workflows.preparation",
                                     "lammps_triax.yade.check", "lammps_triax.workflows.bench",
                                     "lammps_triax.discrepancy.study", "lammps_triax.report"])
def test_library_import_error_is_loud(monkeypatch, library):
    """The library modules the command modules import (those the old registry imported with ImportError
    swallowed; yade-check's now in yade/check.py): broken, the CLI now fails."""
    with pytest.raises(ImportError):
        _reimport_cli(monkeypatch, library)


def test_register_failure_propagates(monkeypatch):
    def broken(subparsers):
        raise ImportError("broken command module")
    monkeypatch.setattr(cli.COMMANDS[-1], "register", broken)
    with pytest.raises(ImportError, match="broken command module"):
        cli.build_parser()


def test_unknown_command_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["no-such-command"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'no-such-command'" in err
