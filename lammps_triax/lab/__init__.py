"""Laboratory reference data: the Karlsruhe fine sand database (:mod:`.kfsdb`)."""
from lammps_triax.lab.kfsdb import (CURVE_COLUMNS, EMAX, EMIN, ENV_VAR, LabDatabase, LabDataMissing, LabTest,
                    default_kfsdb_path, read_dat, relative_density, void_ratio)

__all__ = ["CURVE_COLUMNS", "EMAX", "EMIN", "ENV_VAR", "LabDatabase", "LabDataMissing", "LabTest",
           "default_kfsdb_path", "read_dat", "relative_density", "void_ratio"]
