"""The point mass's bounds, grid and speeds chosen from recorded positions (issue 20).

Recorded trajectories (people, robots, vehicles) come at their own sampling rate, and the
point-mass defaults (30 x 30, speeds 0.02-0.08) fit the paper's simulation, not them: on
the 19 human trajectories most 30 x 30 cells are never approached and the posterior there
is the prior's. :func:`discretisation_from_positions` reads the scale from the data.

Rule, with ``L`` the lengths of all recorded steps ``|p_{t+1} - p_t|`` that are not zero
(a repeated sample says nothing about how far a step goes) and ``m = median(L)``:

1. **Bounds: the data's extent plus a margin.** The bounding box of every recorded position,
   widened by a margin of ``MARGIN_STEPS * m`` (one median step) on every side, then its
   shorter side widened about its centre to the longer one: a square of side ``W``. The
   margin leaves the outermost recorded positions a typical step from the wall, so that a
   step outwards, which the demonstrator declined, is an action of the MDP and not clipped
   into a self-loop; the square keeps the cells square, so that the 8 headings move alike
   along both axes. Nothing outside the data's reach is modelled: a unit square around data
   that span a tenth of it would give cells nobody approached.
2. **Grid spacing ~ the median step.** ``n_cells = round(W / m)`` (half to even), clipped to
   [:data:`MIN_CELLS`, :data:`MAX_CELLS`]; ``n_grid = n_cells + 1`` grid points a side,
   spacing ``h = W / n_cells``. Then a typical step leaves its cell, so
   it gives a state-action pair (steps within a cell give none: see
   :mod:`bicrl.model.positions`), and the grid is no finer than the data can resolve.
   At a high sampling rate the clip keeps the grid at :data:`MAX_CELLS`: the many short
   steps then cross one cell at a time, which the pairs still record.
3. **Speeds cover the steps.** The multiples ``k h``, ``k = 1, ..., K``, with
   ``K = ceil(q_95(L) / h)`` clipped to [1, :data:`MAX_SPEEDS`]. Multiples of the
   spacing, because the dynamics move by whole grid offsets (:mod:`bicrl.model.pointmass`):
   a speed between two multiples only repeats a successor (an interchangeable action that
   adds nothing but cost); the 95th percentile, so that a single jump in the data does not
   add actions that no other step uses (a step longer than the fastest action is still
   matched to the best one).

Each of ``bounds`` and ``n_grid`` may be fixed by the caller (ENV.json); the rest follows
from it: with fixed bounds of sides ``W_x, W_y``, ``W = max(W_x, W_y)`` in rule 2 and ``h``
the larger spacing in rule 3; with a fixed ``n_grid``, ``h = W / (n_grid - 1)``.

The figures it gives on the shipped human data are in the README ("Continuous
trajectories").
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = [
    "MARGIN_STEPS",
    "MAX_CELLS",
    "MAX_SPEEDS",
    "MIN_CELLS",
    "SPEED_QUANTILE",
    "PointMassDiscretisation",
    "discretisation_from_positions",
    "step_lengths",
]

MIN_CELLS = 5
"""Fewest cells a side: with 5 or more the point mass's default goal disc (radius 0.1 around
(0.5, 1)) holds a grid point, and the map still has an inside and an outside."""
MAX_CELLS = 20
"""Most cells a side (21 x 21 = 441 states): a sweep of the default sampler costs 2S + 20
value-iteration solves, so a finer grid costs minutes per run for data that cross one cell
a step anyway."""
MAX_SPEEDS = 4
"""Most speeds (multiples of the spacing) chosen from the data."""
MARGIN_STEPS = 1.0
"""The margin around the data's extent, in median steps (rule 1)."""
SPEED_QUANTILE = 0.95
"""The share of the recorded steps no longer than the fastest chosen speed, where possible."""
# A step length equal to k spacings up to float error gives k speeds, not k + 1.
_TOLERANCE = 1e-9


class PointMassDiscretisation(NamedTuple):
    """The grid and speeds of a point mass, chosen from recorded positions.

    Attributes
    ----------
    n_grid : int
        Grid points a side (``n_grid - 1`` cells a side).
    speeds : tuple of float, shape (n_speeds,)
        Action speeds, the multiples ``k`` :attr:`spacing`, ``k = 1, ..., n_speeds``.
    bounds : tuple of (x_min, y_min), (x_max, y_max)
        The rectangle the grid covers.
    median_step : float
        Median recorded step length (zero-length steps left out).
    quantile_step : float
        The :data:`SPEED_QUANTILE` quantile of the recorded step lengths.
    n_steps : int
        Number of non-zero recorded steps the choice rests on.
    extent : ndarray, shape (2, 2), float
        ``[[x_min, y_min], [x_max, y_max]]`` of the recorded positions.
    """

    n_grid: int
    speeds: tuple[float, ...]
    bounds: tuple[tuple[float, float], tuple[float, float]]
    median_step: float
    quantile_step: float
    n_steps: int
    extent: np.ndarray

    @property
    def spacing(self) -> float:
        """The larger grid spacing, ``max(x_max - x_min, y_max - y_min) / (n_grid - 1)``."""
        (x_min, y_min), (x_max, y_max) = self.bounds
        return max(x_max - x_min, y_max - y_min) / (self.n_grid - 1)

    def pointmass_arguments(self) -> dict:
        """``{"n_grid", "speeds", "bounds"}``: keyword arguments of :func:`~bicrl.model.pointmass.pointmass`."""
        return {"n_grid": self.n_grid, "speeds": list(self.speeds), "bounds": [list(corner) for corner in self.bounds]}

    def describe(self, given=()) -> str:
        """One line saying what was chosen and why; ``given`` names the choices the user made instead."""
        grid = (
            f"{self.n_grid} x {self.n_grid} grid from the environment"
            if "n_grid" in given
            else f"{self.n_grid} x {self.n_grid} grid (spacing {self.spacing:.3g}, the median step "
            f"{self.median_step:.3g} rounded to the side over a whole number of cells, {MIN_CELLS}-{MAX_CELLS} cells)"
        )
        speeds = (
            "speeds from the environment"
            if "speeds" in given
            else f"speeds {', '.join(f'{speed:.3g}' for speed in self.speeds)} (multiples of the spacing up to the "
            f"{100 * SPEED_QUANTILE:g}th-percentile step {self.quantile_step:.3g})"
        )
        (x_min, y_min), (x_max, y_max) = self.extent
        (left, bottom), (right, top) = self.bounds
        square = f"x {left:.3g} to {right:.3g}, y {bottom:.3g} to {top:.3g}"
        bounds = (
            f"bounds {square} from the environment"
            if "bounds" in given
            else f"bounds {square} (the data span x {x_min:.3g} to {x_max:.3g}, y {y_min:.3g} to {y_max:.3g}, "
            f"plus a margin of {MARGIN_STEPS:g} median step, made square)"
        )
        return f"Discretisation from {self.n_steps} recorded steps: {bounds}; {grid}; {speeds}"


def step_lengths(trajectories) -> np.ndarray:
    """The lengths of every recorded step, zero-length steps left out.

    Parameters
    ----------
    trajectories : sequence of array_like, each shape (T_i, 2)
        Positions ``(x, y)`` in time order.

    Returns
    -------
    ndarray, shape (n_steps,), float
        ``|p_{t+1} - p_t|`` over all trajectories, in order, where it is above zero.

    Raises
    ------
    ValueError
        If a trajectory is not a finite (T, 2) array.
    """
    lengths = []
    for index, trajectory in enumerate(trajectories):
        xy = np.asarray(trajectory, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or not np.all(np.isfinite(xy)):
            raise ValueError(f"trajectories[{index}] must be a finite (T, 2) array, got shape {xy.shape}")
        lengths.append(np.linalg.norm(np.diff(xy, axis=0), axis=-1))
    if not lengths:
        raise ValueError("trajectories is empty: at least one trajectory is needed")
    length = np.concatenate(lengths)
    return length[length > 0]


def discretisation_from_positions(trajectories, n_grid: int | None = None, bounds=None) -> PointMassDiscretisation:
    """Choose the point mass's bounds, grid and speeds from recorded positions (rule in the module docstring).

    Parameters
    ----------
    trajectories : sequence of array_like, each shape (T_i, 2)
        Positions ``(x, y)`` in time order (as read by :func:`bicrl.io.read_position_files`).
    n_grid : int, optional
        A grid the caller has fixed (``>= 2``): then its spacing follows from the bounds.
    bounds : ((x_min, y_min), (x_max, y_max)), optional
        A rectangle the caller has fixed: then it is not chosen from the data's extent.

    Returns
    -------
    PointMassDiscretisation

    Raises
    ------
    ValueError
        If a trajectory is not a finite (T, 2) array, ``n_grid`` is not an integer >= 2,
        ``bounds`` is not an increasing rectangle, or no trajectory ever moves (no step to
        take a scale from).
    """
    if n_grid is not None and (isinstance(n_grid, bool) or not isinstance(n_grid, (int, np.integer)) or n_grid < 2):
        raise ValueError(f"n_grid must be an integer >= 2, got {n_grid!r}")
    length = step_lengths(trajectories)
    if length.size == 0:
        raise ValueError(
            "no trajectory moves (every recorded step has length 0): no step length to choose the grid from; "
            "set n_grid and speeds in the environment"
        )
    median_step = float(np.median(length))
    quantile_step = float(np.quantile(length, SPEED_QUANTILE))
    xy = np.concatenate([np.asarray(trajectory, dtype=np.float64) for trajectory in trajectories])
    extent = np.stack([xy.min(axis=0), xy.max(axis=0)])
    if bounds is None:
        lower, upper = extent[0] - MARGIN_STEPS * median_step, extent[1] + MARGIN_STEPS * median_step
        half_side = float(np.max(upper - lower)) / 2.0
        centre = (lower + upper) / 2.0
        lower, upper = centre - half_side, centre + half_side
    else:
        lower, upper = (np.asarray(corner, dtype=np.float64) for corner in bounds)
        if lower.shape != (2,) or upper.shape != (2,) or not np.all(lower < upper):
            raise ValueError(f"bounds must be [[x_min, y_min], [x_max, y_max]] with min < max, got {bounds!r:.80}")
    side = float(np.max(upper - lower))
    n_cells = int(np.clip(round(side / median_step), MIN_CELLS, MAX_CELLS)) if n_grid is None else int(n_grid) - 1
    spacing = side / n_cells
    n_speeds = int(np.clip(math.ceil(quantile_step / spacing - _TOLERANCE), 1, MAX_SPEEDS))
    return PointMassDiscretisation(
        n_grid=n_cells + 1,
        speeds=tuple(k * spacing for k in range(1, n_speeds + 1)),
        bounds=((float(lower[0]), float(lower[1])), (float(upper[0]), float(upper[1]))),
        median_step=median_step,
        quantile_step=quantile_step,
        n_steps=int(length.size),
        extent=extent,
    )
