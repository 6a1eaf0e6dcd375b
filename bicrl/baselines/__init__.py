"""Baselines of the paper's experiments: GICI (Scobee and Sastry, 2020) and the max-ent trajectory model it fits."""

from bicrl.baselines.gici import GICIResult, gici
from bicrl.baselines.maxent import (
    maxent_first_visit_probabilities,
    maxent_log_partition,
    maxent_trajectory_log_likelihoods,
)

__all__ = [
    "GICIResult",
    "gici",
    "maxent_first_visit_probabilities",
    "maxent_log_partition",
    "maxent_trajectory_log_likelihoods",
]
