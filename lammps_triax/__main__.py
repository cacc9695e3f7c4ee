import sys

from lammps_triax.cli import main

sys.exit(main())
