"""The package as a user installs it: a wheel built from the checkout, installed (not editable) in a
fresh virtual environment, renders and runs a program from an empty folder, gives the same history
as the checkout itself, and writes nothing outside its output folder."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT, tiny_program

#: what the sdist carries (MANIFEST.in, pyproject.toml): enough to build the wheel
SOURCES = ("lammps_triax", "templates", "pyproject.toml", "setup.py", "MANIFEST.in", "README.md")

TINY = tiny_program(eps_a_end=0.004)


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "LAMMPS_TRIAX_TEMPLATES")}
    return env | extra


def _run(cmd, **kw) -> subprocess.CompletedProcess:
    res = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=600, **kw)
    assert res.returncode == 0, f"{cmd}:\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"
    return res


@pytest.fixture(scope="module")
def venv_python(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"
    src.mkdir()
    for name in SOURCES:  # a copy, so the build writes nothing into the checkout
        s = ROOT / name
        if s.is_dir():
            shutil.copytree(s, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "_templates"))
        else:
            shutil.copy2(s, src / name)
    dist = base / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", dist, src])
    wheel, = dist.glob("lammps_triax-*.whl")
    venv = base / "venv"
    # the environment's packages (lammps, numpy, ...) are reused; lammps_triax itself comes from the wheel
    _run([sys.executable, "-m", "venv", "--system-site-packages", venv])
    py = venv / "bin" / "python"
    _run([py, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--ignore-installed", wheel])
    return py


def test_wheel_carries_templates_and_imports_from_the_venv(venv_python, tmp_path):
    res = _run([venv_python, "-c", "import lammps_triax, lammps_triax.lammps.render as r; "
                "print(lammps_triax.__file__); print(r.templates_dir())"], cwd=tmp_path, env=_env())
    module, templates = res.stdout.split()
    venv = venv_python.parents[1]
    assert Path(module).is_relative_to(venv), module
    assert Path(templates).is_relative_to(venv) and Path(templates).name == "_templates"
    shipped = sorted(p.relative_to(templates).as_posix() for p in Path(templates).rglob("*.j2"))
    assert shipped == sorted(p.relative_to(ROOT / "templates").as_posix() for p in (ROOT / "templates").rglob("*.j2"))


def test_installed_wheel_runs_a_program_like_the_checkout(venv_python, tmp_path):
    histories = {}
    for label, python, env in (("wheel", venv_python, _env()),
                               ("checkout", Path(sys.executable), _env(PYTHONPATH=str(ROOT)))):
        work = tmp_path / label
        work.mkdir()
        (work / "tiny.toml").write_text(TINY)
        _run([python, "-m", "lammps_triax", "run", "tiny.toml", "--out", "out", "--quiet"], cwd=work, env=env)
        # nothing written beside the program and the output folder (a stray history.csv was, once)
        assert sorted(p.name for p in work.iterdir()) == ["out", "tiny.toml"]
        run = work / "out" / "tiny" / "tiny"
        histories[label] = (run / "history.csv").read_bytes()
        assert histories[label].count(b"\n") > 5
        if label == "wheel":
            import json
            rec = json.loads((run / "run.json").read_text())
            assert rec["status"] == "complete"
            assert rec["versions"]["lammps_triax_git"] is None  # not the hash of a repository around the venv
    assert histories["wheel"] == histories["checkout"]
