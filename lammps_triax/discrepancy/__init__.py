"""Lab-vs-simulation discrepancy: curve features (:mod:`.features`) and the ranking of
candidate mechanisms that could explain a discrepancy (:mod:`.ranking`).

The diagnosis (``lammps-triax diagnose``, :mod:`.study`) is built from steps, each a module:
:mod:`.options` (its settings), :mod:`.measured` (the lab tests), :mod:`.checks` (every input,
before any run), :mod:`.design` (which runs it needs, the default simulator), :mod:`.matching`
(density matching), :mod:`.curves` (features and curve errors of a test), :mod:`.runtable`
(the completed runs), :mod:`.noise` (seed scatter), :mod:`.discrepancies` (what is wrong),
:mod:`.mechanisms` (the candidates), :mod:`.study` (the steps in order) and :mod:`.report`
(diagnosis.json, report.md, figures); :mod:`.synthetic` makes measured data with the simulator."""
from lammps_triax.discrepancy.features import (CurveErrors, DrainedFeatures, LinearFit, PowerLawFit, UndrainedFeatures,
                       curve_errors, curve_from_history, drained_features, extract_features,
                       friction_angle_deg, friction_density_trend, linear_fit,
                       secant_modulus_MPa, stiffness_exponent, undrained_features)
from lammps_triax.discrepancy.ranking import (MechanismFit, RankingResult, discrepancy_vector, noise_sigma,
                      rank_mechanisms, two_point_signature)

__all__ = ["CurveErrors", "DrainedFeatures", "LinearFit", "PowerLawFit", "UndrainedFeatures",
           "curve_errors", "curve_from_history", "drained_features", "extract_features",
           "friction_angle_deg", "friction_density_trend", "linear_fit", "secant_modulus_MPa",
           "stiffness_exponent", "undrained_features",
           "MechanismFit", "RankingResult", "discrepancy_vector", "noise_sigma",
           "rank_mechanisms", "two_point_signature"]
