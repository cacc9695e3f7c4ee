"""Build hook: ship the top-level ``templates/`` inside the package as ``lammps_triax/_templates``.

The templates stay at the repository's top level (the project's fixed layout; an editable install
reads them there), and a wheel or a non-editable ``pip install .`` carries a copy, so that an
installed package renders its inputs from any folder (``lammps_triax.lammps.render.templates_dir``).
Everything else is declared in pyproject.toml.
"""
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildPyWithTemplates(build_py):
    def run(self):
        super().run()
        if self.editable_mode:  # an editable install reads the checkout's templates/
            return
        src = Path(__file__).resolve().parent / "templates"
        dst = Path(self.build_lib) / "lammps_triax" / "_templates"
        if dst.exists():
            shutil.rmtree(dst)
        shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))


setup(cmdclass={"build_py": BuildPyWithTemplates})
