"""A gridworld's actions, without JAX: the file readers check DEMOS.csv against them before JAX is imported.

Actions: 0 up (row - 1), 1 down (row + 1), 2 left (col - 1), 3 right (col + 1);
:mod:`bicrl.model.gridworld` builds its MDPs from these offsets.
"""

import numpy as np

__all__ = ["ACTION_NAMES", "ACTION_OFFSETS"]

ACTION_NAMES = ("up", "down", "left", "right")
ACTION_OFFSETS = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])
