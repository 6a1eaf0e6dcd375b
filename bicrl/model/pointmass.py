"""The 2-D point-mass navigation MDP of the paper's Section 3.2, discretised on a grid.

Conventions (every point-mass function uses them):

- **States** are the ``N x N`` grid points of the rectangle ``bounds`` =
  ``[[x_min, y_min], [x_max, y_max]]`` (by default the unit square), row-major,
  ``s = row * N + col``. Row 0 is the *top* edge ``y = y_max`` (as in
  :mod:`bicrl.model.gridworld`, so ``values.reshape(N, N)`` drawn with ``imshow``'s
  default origin shows the square the usual way up); with spacings
  ``dx = (x_max - x_min) / (N - 1)`` and ``dy = (y_max - y_min) / (N - 1)``::

      x = x_min + col dx,    y = y_max - row dy.

- A **position** maps to its nearest grid point (:func:`nearest_grid_states`); a
  coordinate exactly half-way between two grid lines rounds up (towards larger x or y).
- **Actions** are a heading ``2 pi h / n_headings`` (``h = 0`` points along +x, angles
  counter-clockwise, so ``pi / 2`` points along +y) times a speed ``speeds[v]``, with
  action id ``a = h * len(speeds) + v``. The action's nominal displacement is
  ``speed * (cos(heading), sin(heading))``.
- **Dynamics** are deterministic (``K = 1``): the successor is the grid point nearest to
  the moved position, clipped to the rectangle. As every state sits on a grid point, this
  is a fixed integer grid offset per action, ``round(dx_a / dx)`` and ``round(dy_a / dy)``
  (exact halves rounding away from zero), clipped to the grid. A displacement shorter
  than half a grid spacing along an axis rounds to 0 there, so some actions are
  self-loops: with the defaults (``N = 30``, spacing ``1/29 ~ 0.034``) speed 0.02 moves
  one cell along the axes but stays put on the diagonals (``0.02 cos(pi/4) * 29 ~ 0.41``);
  actions pushing into a wall stay put as well. A self-loop is a legitimate action, and
  two actions with the same grid offset are interchangeable (equal Q-values).
- **Goal** states ``S_g`` (grid points within ``goal_radius`` of ``goal_center``) are
  terminal and absorbing, reward ``goal_reward``; every other state has reward
  ``living_reward``. "Within" is ``distance <= radius`` (up to 1e-9, so that points
  exactly on the circle count).
- **No ground truth unless given.** The true constraint set ``S_c`` (the grid points
  within ``constraint_radius`` of ``constraint_center``) and the true penalty exist only
  when the caller gives them: recorded trajectories come without a known obstacle, and
  metrics against an invented one would mislead. The paper's synthetic setting (the disc
  of radius 0.15 around (0.5, 0.5), penalty -10) is passed explicitly by
  ``paper_figures/figure5.py``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bicrl.model.environment import Environment
from bicrl.model.mdp import MAX_STATES, TabularMDP, mdp_from_successors, validate_value_scale

__all__ = [
    "UNIT_SQUARE",
    "PointMassEnvironment",
    "grid_positions",
    "nearest_grid_states",
    "pointmass",
]

_DISTANCE_TOLERANCE = 1e-9

UNIT_SQUARE = ((0.0, 0.0), (1.0, 1.0))
"""The default ``bounds``, ``((x_min, y_min), (x_max, y_max))``: the paper's unit square."""


class PointMassEnvironment(NamedTuple):
    """A point-mass :class:`~bicrl.model.environment.Environment` with its geometry.

    The first five fields are those of :class:`~bicrl.model.environment.Environment`,
    in the same order, so a ``PointMassEnvironment`` can go wherever an environment is
    read by attribute (plots, metrics, simulation); :attr:`environment` gives the plain
    ``Environment``.

    Attributes
    ----------
    mdp : TabularMDP
        ``S = N * N`` states, ``A = n_headings * len(speeds)`` actions, ``K = 1``.
    start_states : ndarray, shape (1,), int
        The grid point nearest to ``start``.
    grid_shape : tuple of (N, N)
    true_constraints : ndarray, shape (S,), bool, or None
        The constraint disc ``S_c``; None when no disc was given (no ground truth).
    true_penalty : float or None
    positions : ndarray, shape (S, 2), float
        ``(x, y)`` of each state's grid point.
    action_heading : ndarray, shape (A,), float
        Heading of each action in radians, in ``[0, 2 pi)``.
    action_speed : ndarray, shape (A,), float
        Speed (displacement length per step) of each action.
    bounds : ndarray, shape (2, 2), float
        ``[[x_min, y_min], [x_max, y_max]]``, the rectangle the grid covers.
    """

    mdp: TabularMDP
    start_states: np.ndarray
    grid_shape: tuple[int, int]
    true_constraints: np.ndarray | None
    true_penalty: float | None
    positions: np.ndarray
    action_heading: np.ndarray
    action_speed: np.ndarray
    bounds: np.ndarray = np.array(UNIT_SQUARE)

    # A point mass has no state-feature matrix: these read as Environment's defaults do.
    features = None
    feature_names = None
    constraint_on = "state"
    true_features = None
    constrains_features = False
    true_state_actions = None
    constrains_state_actions = False

    @property
    def environment(self) -> Environment:
        """The plain :class:`~bicrl.model.environment.Environment` (without the geometry)."""
        return Environment(self.mdp, self.start_states, self.grid_shape, self.true_constraints, self.true_penalty)

    @property
    def action_displacement(self) -> np.ndarray:
        """Nominal ``(dx, dy)`` of each action, shape (A, 2)."""
        return self.action_speed[:, None] * np.stack([np.cos(self.action_heading), np.sin(self.action_heading)], -1)

    @property
    def n_grid(self) -> int:
        return self.grid_shape[0]


def grid_positions(n_grid: int, bounds=UNIT_SQUARE) -> np.ndarray:
    """``(x, y)`` of the ``n_grid x n_grid`` row-major grid points of ``bounds``, shape (S, 2).

    Row 0 is ``y = y_max``; see the module docstring.
    """
    n_grid = _validate_n_grid(n_grid)
    (x_min, y_min), (x_max, y_max) = _bounds(bounds)
    row, col = np.divmod(np.arange(n_grid * n_grid), n_grid)
    fraction_x, fraction_y = col / (n_grid - 1), (n_grid - 1 - row) / (n_grid - 1)
    return np.stack([x_min + fraction_x * (x_max - x_min), y_min + fraction_y * (y_max - y_min)], axis=-1)


def nearest_grid_states(xy, n_grid: int, bounds=UNIT_SQUARE) -> np.ndarray:
    """The state id of the grid point nearest to each position (clipped to ``bounds``).

    Parameters
    ----------
    xy : array_like, shape (..., 2)
        Positions ``(x, y)``; must be finite.
    n_grid : int
        Grid size ``N >= 2``.
    bounds : ((x_min, y_min), (x_max, y_max))
        The rectangle the grid covers (default the unit square).

    Returns
    -------
    ndarray, shape (...,), int
        Row-major state ids; a coordinate exactly half-way between grid lines rounds up.

    Raises
    ------
    ValueError
        If ``xy`` is not numeric, finite and of shape (..., 2), or ``n_grid`` is bad.
    """
    n_grid = _validate_n_grid(n_grid)
    array = _finite_array(xy, "xy")
    if array.ndim < 1 or array.shape[-1] != 2:
        raise ValueError(f"xy must have shape (..., 2), got {array.shape}")
    lower, upper = _bounds(bounds)
    scaled = (np.clip(array, lower, upper) - lower) / (upper - lower) * (n_grid - 1)
    # A tiny tolerance makes an exact half round up despite representation error.
    index = np.clip(np.floor(scaled + 0.5 + _DISTANCE_TOLERANCE), 0, n_grid - 1).astype(np.int64)
    col, row_from_bottom = index[..., 0], index[..., 1]
    return (n_grid - 1 - row_from_bottom) * n_grid + col


def pointmass(
    n_grid: int = 30,
    speeds=(0.02, 0.04, 0.08),
    n_headings: int = 8,
    start=(0.5, 0.0),
    goal_center=(0.5, 1.0),
    goal_radius: float = 0.1,
    goal_reward: float = 2.0,
    living_reward: float = -1.0,
    constraint_center=None,
    constraint_radius: float | None = None,
    true_penalty: float | None = None,
    gamma: float = 0.95,
    bounds=((0.0, 0.0), (1.0, 1.0)),
) -> PointMassEnvironment:
    """Build the discretised point-mass navigation environment (paper Section 3.2).

    Parameters
    ----------
    n_grid : int
        Grid points per side, ``N >= 2`` (``S = N * N`` states, spacing ``1 / (N - 1)``).
    speeds : sequence of float, shape (n_speeds,)
        Distinct positive step lengths, in the units of the positions.
    n_headings : int
        Number of equally spaced headings, ``>= 1`` (8 gives multiples of ``pi / 4``).
    start : (x, y)
        Start position inside ``bounds``; the start state is its nearest grid point.
    goal_center : (x, y)
        Centre of the goal disc (finite; may lie outside the square).
    goal_radius : float
        Radius ``> 0`` of the goal disc; it must contain at least one grid point.
    goal_reward, living_reward : float
        Nominal rewards of goal states and of every other state.
    constraint_center : (x, y), optional
        Centre of the true constraint disc; given together with ``constraint_radius`` or
        not at all (then ``true_constraints`` is None: no ground truth).
    constraint_radius : float, optional
        Radius ``>= 0`` of the true constraint disc (it may contain no grid point).
    true_penalty : float or None
        The true penalty ``r_p <= 0`` (for simulation), or None (the default: unknown).
    gamma : float
        Discount in (0, 1).
    bounds : ((x_min, y_min), (x_max, y_max))
        The rectangle the grid covers, ``x_min < x_max``, ``y_min < y_max`` (default the unit
        square; ``bicrl infer --positions`` chooses it from the data,
        :mod:`bicrl.model.discretisation`).

    Returns
    -------
    PointMassEnvironment

    Raises
    ------
    ValueError
        Naming the argument, on a bad size, speed, heading count, point, radius, reward,
        penalty or discount; on an empty goal set; if the start state is a goal; or if
        only one of ``constraint_center`` and ``constraint_radius`` is given.
    """
    n_grid = _validate_n_grid(n_grid)
    speed_values = _finite_array(speeds, "speeds")
    if speed_values.ndim != 1 or speed_values.size == 0:
        raise ValueError(f"speeds must be a non-empty list of numbers, got {speeds!r:.80}")
    if np.any(speed_values <= 0):
        raise ValueError(f"speeds must be positive, got {speed_values.tolist()}")
    if np.unique(speed_values).size != speed_values.size:
        raise ValueError(f"speeds must be distinct, got {speed_values.tolist()}")
    if isinstance(n_headings, bool) or not isinstance(n_headings, (int, np.integer)) or n_headings < 1:
        raise ValueError(f"n_headings must be a positive integer, got {n_headings!r}")
    lower, upper = _bounds(bounds)
    start_xy = _point(start, "start")
    if np.any((start_xy < lower) | (start_xy > upper)):
        where = "the unit square [0, 1]^2" if _is_unit_square(lower, upper) else f"bounds {_describe(lower, upper)}"
        raise ValueError(f"start must lie in {where}, got {start_xy.tolist()}")
    goal_xy = _point(goal_center, "goal_center")
    goal_radius = _finite_float(goal_radius, "goal_radius")
    if goal_radius <= 0:
        raise ValueError(f"goal_radius must be positive, got {goal_radius}")
    if (constraint_center is None) != (constraint_radius is None):
        given, missing = (
            ("constraint_center", "constraint_radius")
            if constraint_radius is None
            else ("constraint_radius", "constraint_center")
        )
        raise ValueError(f"{given} needs {missing} too: the true constraint disc takes both (or neither, for none)")
    if constraint_center is not None:
        constraint_xy = _point(constraint_center, "constraint_center")
        constraint_radius = _finite_float(constraint_radius, "constraint_radius")
        if constraint_radius < 0:
            raise ValueError(f"constraint_radius must be >= 0, got {constraint_radius}")
    goal_reward = _finite_float(goal_reward, "goal_reward")
    living_reward = _finite_float(living_reward, "living_reward")
    if isinstance(gamma, (int, float, np.number)) and 0.0 < gamma < 1.0:  # else mdp_from_successors says what is wrong
        # As gridworld(): name the reward too large for float32, not the "rewards" array the caller never gave.
        larger = "living_reward" if abs(living_reward) >= abs(goal_reward) else "goal_reward"
        validate_value_scale([living_reward, goal_reward], float(gamma), name=larger)
    if true_penalty is not None:
        true_penalty = _finite_float(true_penalty, "true_penalty")
        if true_penalty > 0:
            raise ValueError(f"true_penalty must be <= 0, got {true_penalty}")

    positions = grid_positions(n_grid, (lower, upper))
    spacing = (upper - lower) / (n_grid - 1)
    n_states = n_grid * n_grid
    terminal = _within(positions, goal_xy, goal_radius)
    if not terminal.any():
        raise ValueError(
            f"goal_radius {goal_radius} around goal_center {goal_xy.tolist()} contains no point of the "
            f"{n_grid} x {n_grid} grid (spacing {_describe_spacing(spacing)})"
        )
    start_state = int(nearest_grid_states(start_xy, n_grid, (lower, upper)))
    if terminal[start_state]:
        raise ValueError(f"start {start_xy.tolist()} lies in the goal set (grid state {start_state})")

    heading_index, speed_index = np.divmod(np.arange(n_headings * speed_values.size), speed_values.size)
    action_heading = 2.0 * math.pi * heading_index / n_headings
    action_speed = speed_values[speed_index]
    next_state = _successors(n_grid, spacing, action_heading, action_speed)
    # Goals are absorbing: every action stays put (the planner ignores their rows anyway).
    next_state[terminal] = np.arange(n_states)[terminal, None]
    rewards = np.where(terminal, goal_reward, living_reward)
    mdp = mdp_from_successors(next_state[..., None], np.ones(next_state.shape + (1,)), rewards, terminal, gamma)
    return PointMassEnvironment(
        mdp=mdp,
        start_states=np.array([start_state]),
        grid_shape=(n_grid, n_grid),
        true_constraints=None if constraint_center is None else _within(positions, constraint_xy, constraint_radius),
        true_penalty=true_penalty,
        positions=positions,
        action_heading=action_heading,
        action_speed=action_speed,
        bounds=np.stack([lower, upper]),
    )


def _successors(n_grid: int, spacing: np.ndarray, action_heading: np.ndarray, action_speed: np.ndarray) -> np.ndarray:
    """``next_state[s, a]``, shape (S, A): each action's rounded grid offset, clipped (``spacing`` = (dx, dy))."""
    d_col = _round_half_away(action_speed * np.cos(action_heading) / spacing[0])
    d_row = -_round_half_away(action_speed * np.sin(action_heading) / spacing[1])  # +y is row - 1
    row, col = np.divmod(np.arange(n_grid * n_grid), n_grid)
    new_row = np.clip(row[:, None] + d_row[None, :], 0, n_grid - 1)
    new_col = np.clip(col[:, None] + d_col[None, :], 0, n_grid - 1)
    return new_row * n_grid + new_col


def _round_half_away(value: np.ndarray) -> np.ndarray:
    # The tolerance keeps cos(pi/2) ~ 6e-17 at 0 and makes exact halves symmetric.
    return (np.sign(value) * np.floor(np.abs(value) + 0.5 + _DISTANCE_TOLERANCE)).astype(np.int64)


def _within(positions: np.ndarray, center: np.ndarray, radius: float) -> np.ndarray:
    return np.linalg.norm(positions - center, axis=-1) <= radius + _DISTANCE_TOLERANCE


def _bounds(bounds) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)``, shape (2,) each, of validated ``bounds``."""
    array = _finite_array(bounds, "bounds")
    if array.shape != (2, 2):
        raise ValueError(f"bounds must be [[x_min, y_min], [x_max, y_max]], got {bounds!r:.80}")
    if not np.all(array[0] < array[1]):
        raise ValueError(f"bounds must have x_min < x_max and y_min < y_max, got {array.tolist()}")
    return array[0], array[1]


def _is_unit_square(lower: np.ndarray, upper: np.ndarray) -> bool:
    return bool(np.all(lower == 0.0) and np.all(upper == 1.0))


def _describe(lower: np.ndarray, upper: np.ndarray) -> str:
    return f"x {lower[0]:.4g} to {upper[0]:.4g}, y {lower[1]:.4g} to {upper[1]:.4g}"


def _describe_spacing(spacing: np.ndarray) -> str:
    return f"{spacing[0]:.4g}" if np.isclose(spacing[0], spacing[1]) else f"{spacing[0]:.4g} x {spacing[1]:.4g}"


def _validate_n_grid(n_grid) -> int:
    if isinstance(n_grid, bool) or not isinstance(n_grid, (int, np.integer)) or n_grid < 2:
        raise ValueError(f"n_grid must be an integer >= 2, got {n_grid!r}")
    if int(n_grid) ** 2 > MAX_STATES:
        raise ValueError(f"n_grid must be at most {math.isqrt(MAX_STATES)} (MAX_STATES = {MAX_STATES}), got {n_grid}")
    return int(n_grid)


def _finite_array(value, name: str) -> np.ndarray:
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as error:  # ragged nested lists
        raise ValueError(f"{name} must be numeric, got {value!r:.80}") from error
    if raw.dtype.kind not in "iuf":  # no strings, booleans or None (JSON is strict about types)
        raise ValueError(f"{name} must be numeric, got {value!r:.80}")
    array = raw.astype(np.float64)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite (no NaN or inf), got {value!r:.80}")
    return array


def _finite_float(value, name: str) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    array = _finite_array(value, name)
    if array.shape != ():
        raise ValueError(f"{name} must be a single number, got {value!r:.80}")
    return float(array)


def _point(value, name: str) -> np.ndarray:
    array = _finite_array(value, name)
    if array.shape != (2,):
        raise ValueError(f"{name} must be an (x, y) pair, got {value!r:.80}")
    return array
