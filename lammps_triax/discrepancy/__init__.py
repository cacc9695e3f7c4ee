"""Lab-vs-simulation discrepancy: curve features (:mod:`.features`) and the ranking of
candidate mechanisms that could explain a discrepancy (:mod:`.ranking`)."""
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
