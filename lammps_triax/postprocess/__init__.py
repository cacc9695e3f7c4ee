"""Independent route to the sample's state: the per-atom and per-contact dumps of a run.

``analyse_run(run_dir)`` → DataFrame (one row per dump frame, stage by stage) with the
Love–Weber stress and p′, q, Z, Zm, Z_inner, e, e_inner, the contact-normal fabric and the
fraction of strong contacts; ``compare_with_history`` lines it up with ``history.csv``.
Readers: :mod:`.readers` (MDAnalysis for atoms, pandas for contacts), formulas:
:mod:`.measures`, per-frame analysis: :mod:`.state` (MDAnalysis ``AnalysisBase``).
"""
from lammps_triax.postprocess.cell import Cell
from lammps_triax.postprocess.readers import DumpTable, open_atoms, open_contacts
from lammps_triax.postprocess.run import analyse_run, analyse_stage, compare_with_history, history_with_stage_index, stage_dumps

__all__ = ["Cell", "DumpTable", "open_atoms", "open_contacts", "analyse_run", "analyse_stage",
           "compare_with_history", "history_with_stage_index", "stage_dumps"]
