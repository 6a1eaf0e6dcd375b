"""Position files: one continuous trajectory per CSV file, rows ``x,y``.

One CSV per trajectory, UTF-8, rows ``x,y`` (finite numbers, inside the environment's
``bounds`` where it fixes them) in time order, an optional first row ``x,y`` as header,
blank lines ignored. :func:`bicrl.model.positions.positions_to_demonstrations`
turns the trajectories into state-action pairs.
"""

from __future__ import annotations

import glob
import os
from pathlib import Path

import numpy as np

from bicrl.io.bounded_reads import read_utf8_text

__all__ = ["position_file_paths", "read_position_files"]

_GLOB_CHARACTERS = frozenset("*?[")


def position_file_paths(pattern_or_paths) -> list[Path]:
    """Expand a glob pattern, a path or a list of them into the files to read.

    Each glob pattern's matches are sorted by name; explicit paths keep their order;
    a file named twice is kept once.

    Raises
    ------
    ValueError
        If nothing is given, a pattern matches no file, or a path is not a file.
    """
    if isinstance(pattern_or_paths, (str, os.PathLike)):
        items = [pattern_or_paths]
    else:
        try:
            items = list(pattern_or_paths)
        except TypeError:
            raise ValueError(
                f"pattern_or_paths must be a path, a glob pattern or a list of them, got {pattern_or_paths!r:.80}"
            ) from None
    if not items:
        raise ValueError("pattern_or_paths is empty: name at least one position file")
    paths: list[Path] = []
    for item in items:
        if not isinstance(item, (str, os.PathLike)):
            raise ValueError(f"pattern_or_paths must hold paths or glob patterns, got {item!r:.80}")
        text = os.fspath(item)
        if _GLOB_CHARACTERS & set(text):
            matches = sorted(glob.glob(text))
            if not matches:
                raise ValueError(f"position file pattern {text!r} matches no file")
            paths.extend(Path(match) for match in matches)
        elif Path(text).is_file():
            paths.append(Path(text))
        else:
            raise ValueError(f"position file {text!r} does not exist or is not a file")
    return list(dict.fromkeys(paths))


def read_position_files(pattern_or_paths, bounds=None) -> list[np.ndarray]:
    """Read one trajectory per CSV file (format in the module docstring).

    Parameters
    ----------
    pattern_or_paths : str, path, or sequence of them
        Files or glob patterns, expanded by :func:`position_file_paths`.
    bounds : ((x_min, y_min), (x_max, y_max)), optional
        The rectangle every position must lie in (ENV.json's ``bounds``); None accepts any
        finite position (``bicrl infer --positions`` then chooses the bounds from the data).

    Returns
    -------
    list of ndarray, each shape (T, 2), float
        One array of ``(x, y)`` rows per file, in the order of :func:`position_file_paths`.

    Raises
    ------
    ValueError
        Naming the file and the line: bytes that are not UTF-8, a row without exactly two
        columns, a non-numeric cell or a header other than ``x,y``, NaN or inf, a position
        outside ``bounds``, or a file without positions.
    """
    if bounds is not None:
        bounds = np.asarray(bounds, dtype=np.float64)
        if bounds.shape != (2, 2) or not np.all(bounds[0] < bounds[1]):
            raise ValueError(f"bounds must be [[x_min, y_min], [x_max, y_max]] with min < max, got {bounds.tolist()}")
    return [_read_position_file(path, bounds) for path in position_file_paths(pattern_or_paths)]


def _cell_float(text: str) -> float:
    # float() reads "0_5" as 5.0, a Python literal rather than a number in a CSV file.
    if "_" in text:
        raise ValueError(text)
    return float(text)


def _outside(bounds: np.ndarray) -> str:
    (x_min, y_min), (x_max, y_max) = bounds.tolist()
    if (x_min, y_min, x_max, y_max) == (0.0, 0.0, 1.0, 1.0):
        return "the unit square [0, 1]^2"
    return f"the bounds [[{x_min:g}, {y_min:g}], [{x_max:g}, {y_max:g}]]"


def _read_position_file(path: Path, bounds: np.ndarray | None) -> np.ndarray:
    text = read_utf8_text(path)
    lines = text.split("\n")
    rows = []
    for number, line in enumerate(lines, start=1):
        line = line.strip()
        if not line:
            continue
        cells = [cell.strip() for cell in line.split(",")]
        if len(cells) != 2:
            raise ValueError(f"{path}: line {number}: expected 2 columns x,y, got {len(cells)}: {line!r:.80}")
        if not rows and [cell.strip("\"'").lower() for cell in cells] == ["x", "y"]:
            rows.append(None)  # the header (first non-blank row only): not a position
            continue
        try:
            x, y = _cell_float(cells[0]), _cell_float(cells[1])
        except ValueError:
            expected = "two numbers or the header x,y" if not rows else "two numbers"
            raise ValueError(f"{path}: line {number}: expected {expected}, got {line!r:.80}") from None
        if not (np.isfinite(x) and np.isfinite(y)):
            raise ValueError(f"{path}: line {number}: position ({x}, {y}) is not finite")
        if bounds is not None and not (bounds[0, 0] <= x <= bounds[1, 0] and bounds[0, 1] <= y <= bounds[1, 1]):
            raise ValueError(f"{path}: line {number}: position ({x}, {y}) lies outside {_outside(bounds)}")
        rows.append((x, y))
    positions = [row for row in rows if row is not None]
    if not positions:
        raise ValueError(f"{path}: line {len(lines)}: no positions (expected rows x,y)")
    return np.asarray(positions, dtype=np.float64)
