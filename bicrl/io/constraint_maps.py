"""A per-state constraint map (``bicrl predict --out``) as CSV or JSON, written atomically.

CSV: a header and one row per state, ``state,probability`` (a gridworld adds ``row`` and
``col`` first). JSON: an object with ``"grid_shape"`` (``[rows, cols]`` or null) and
``"probability"`` (one number per state, in state order).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bicrl.io.atomic_writes import atomic_write, text_writer

__all__ = ["CONSTRAINT_MAP_SUFFIXES", "constraint_map_text", "write_constraint_map"]

CONSTRAINT_MAP_SUFFIXES = (".csv", ".json")


def constraint_map_text(probability, grid_shape, suffix: str) -> str:
    """The file's text for ``suffix`` ``".csv"`` or ``".json"``.

    Parameters
    ----------
    probability : array_like, shape (S,)
        Per state, in state order (row-major on a grid).
    grid_shape : (rows, cols) or None
    suffix : {".csv", ".json"}

    Raises
    ------
    ValueError
        On another suffix.
    """
    probability = np.asarray(probability, dtype=np.float64)
    if suffix == ".json":
        record = {
            "grid_shape": None if grid_shape is None else [int(grid_shape[0]), int(grid_shape[1])],
            "probability": [float(value) for value in probability],
        }
        return json.dumps(record, indent=2, allow_nan=False) + "\n"
    if suffix != ".csv":
        raise ValueError(f"constraint map: suffix must be one of {', '.join(CONSTRAINT_MAP_SUFFIXES)}, got {suffix!r}")
    if grid_shape is None:
        lines = ["state,probability", *(f"{state},{float(value)!r}" for state, value in enumerate(probability))]
    else:
        cols = grid_shape[1]
        lines = ["row,col,state,probability"]
        lines += [f"{state // cols},{state % cols},{state},{float(value)!r}" for state, value in enumerate(probability)]
    return "\n".join(lines) + "\n"


def write_constraint_map(path, probability, grid_shape=None) -> Path:
    """Write the map at ``path`` (its suffix picks CSV or JSON), atomically.

    Raises
    ------
    ValueError
        On a suffix other than ``.csv`` and ``.json``, before anything is written.
    """
    path = Path(path)
    return atomic_write(path, text_writer(constraint_map_text(probability, grid_shape, path.suffix.lower())))
