"""Execute analysis/thesis_reproduction.ipynb in place (its outputs committed), full mode by default.

    THESIS_RUNS=runs/thesis python3 analysis/run_thesis_notebook.py
"""
import sys
from pathlib import Path

import nbclient
import nbformat

HERE = Path(__file__).resolve().parent
nb_path = HERE / "thesis_reproduction.ipynb"
nb = nbformat.read(nb_path, as_version=4)
nbclient.NotebookClient(nb, timeout=1200, kernel_name="python3", resources={"metadata": {"path": str(HERE)}}).execute()
nbformat.write(nb, nb_path)
print(nb_path, file=sys.stderr)
