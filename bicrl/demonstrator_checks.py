"""Checks of a demonstrator column without JAX: DEMOS.csv is checked with them before JAX is imported."""

import numpy as np

__all__ = ["shared_trajectory"]


def shared_trajectory(trajectory_ids, demonstrator_ids) -> tuple[int, int] | None:
    """The first pair whose trajectory id an earlier pair of another demonstrator holds:
    ``(that earlier pair, this pair)``, or None where each trajectory is one demonstrator's."""
    demonstrators = np.asarray(demonstrator_ids).tolist()
    first_pair: dict[int, int] = {}
    for index, trajectory in enumerate(np.asarray(trajectory_ids).tolist()):
        first = first_pair.setdefault(trajectory, index)
        if demonstrators[first] != demonstrators[index]:
            return first, index
    return None
