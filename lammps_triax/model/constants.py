"""Numbers the study fixes once, used by several stages (one place for each).

The limit void ratios (study §3.2.5): a sample compressed isotropically to ``LIMIT_P_KPA`` with
μ_prep = ``MU_DENSE`` gives the densest state (e_min), with μ_prep = ``MU_LOOSE`` the loosest (e_max).
"""
#: μ_prep of the densest preparation: frictionless grains pack closest
MU_DENSE: float = 0.0
#: μ_prep of the loosest preparation, tan 27° (the study's e_max state)
MU_LOOSE: float = 0.51
#: pressure (kPa) at which the DEM limit void ratios are measured, as in the study
LIMIT_P_KPA: float = 100.0
