"""shear_figures: a stage's values at axial strains counted from the stage start (analytic history)."""
import math

import numpy as np
import pandas as pd

from lammps_triax.postprocess.history import shear_figures


def test_shear_figures_on_a_linear_history():
    ea = np.linspace(0.0, 0.06, 13)
    prep = pd.DataFrame({"stage": "compress", "eps_a": [0.0, 0.01], "q_kPa": [0.0, 5.0], "p_kPa": [100.0, 200.0],
                         "eps_v": [0.0, 0.02]})
    # the shear stage starts at eps_a = 0.01 and eps_v = 0.02 (both counted from there)
    shear = pd.DataFrame({"stage": "drained", "eps_a": 0.01 + ea, "q_kPa": 5.0 + 1e4 * ea,
                          "p_kPa": 200.0 + 1e4 * ea / 3, "eps_v": 0.02 - 0.5 * ea})
    f = shear_figures(pd.concat([prep, shear], ignore_index=True), "drained", (0.01, 0.05, 0.10))
    assert math.isclose(f["q@1"], 105.0) and math.isclose(f["q@5"], 505.0)
    assert math.isclose(f["p@5"], 200.0 + 500.0 / 3)
    assert math.isclose(f["eps_v@5"], -2.5)                     # in %, from the stage start
    assert math.isnan(f["q@10"])                                # beyond the stage's last row
    # a stage that stops 2e-7 short of its end strain (the stage-end tolerance) still gives it
    short = shear.assign(eps_a=shear.eps_a - 2e-7 * (ea == ea[-1]))
    g = shear_figures(pd.concat([prep, short], ignore_index=True), "drained", (0.06, 0.0601))
    assert math.isclose(g["q@6"], 605.0) and math.isnan(g["q@6.01"])
