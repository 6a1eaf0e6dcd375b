"""Gridworlds in the conventions every bicrl file uses.

- States are row-major, ``s = row * cols + col``, row 0 on top.
- Actions: 0 up (row - 1), 1 down (row + 1), 2 left (col - 1), 3 right (col + 1).
- ``slip`` is the *total* probability of moving to one of the two perpendicular
  neighbours instead (``slip / 2`` each); the paper's "10% chance" is ``slip=0.1``.
- A move off the grid leaves the agent in place.
- Goal states are terminal and absorbing with no future reward: ``V(goal) = R(goal)``.
- Nominal reward ``living_reward`` everywhere except goals (``goal_reward``).
"""

from __future__ import annotations

import numpy as np

from bicrl.grid_conventions import ACTION_NAMES, ACTION_OFFSETS
from bicrl.model.environment import Environment, cells_to_states
from bicrl.model.mdp import MAX_STATES, mdp_from_successors, validate_value_scale

__all__ = ["ACTION_NAMES", "ACTION_OFFSETS", "gridworld", "paper_gridworld", "PAPER_CONSTRAINT_CELLS"]
_PERPENDICULAR = ((2, 3), (2, 3), (0, 1), (0, 1))

PAPER_CONSTRAINT_CELLS = ((4, 0), (4, 1), (4, 2), (0, 4), (1, 4), (2, 4))


def gridworld(
    rows: int,
    cols: int,
    goal,
    start,
    slip: float = 0.0,
    gamma: float = 0.95,
    living_reward: float = -1.0,
    goal_reward: float = 2.0,
    true_constraints=None,
    true_penalty: float | None = None,
) -> Environment:
    """Build a gridworld :class:`~bicrl.model.environment.Environment`.

    Parameters
    ----------
    rows, cols : int
        Grid size, both >= 1.
    goal, start : sequence of (row, col)
        Goal (terminal) cells and start cells.
    slip : float
        Total probability in [0, 1] of slipping to a perpendicular neighbour.
    gamma : float
        Discount in (0, 1).
    living_reward, goal_reward : float
        Nominal rewards of ordinary and goal cells.
    true_constraints : sequence of (row, col), optional
        Known constraint cells (for simulation and metrics).
    true_penalty : float, optional
        Known penalty (for simulation), must be <= 0.

    Raises
    ------
    ValueError
        Naming the argument, on a bad size, cell, slip, gamma or reward.
    """
    for name, value in (("rows", rows), ("cols", cols)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if int(rows) * int(cols) > MAX_STATES:
        raise ValueError(f"rows * cols must be at most MAX_STATES = {MAX_STATES}, got {rows} * {cols} = {rows * cols}")
    slip = _finite_number(slip, "slip")
    if not 0.0 <= slip <= 1.0:
        raise ValueError(f"slip must lie in [0, 1], got {slip}")
    living_reward = _finite_number(living_reward, "living_reward")
    goal_reward = _finite_number(goal_reward, "goal_reward")
    if isinstance(gamma, (int, float, np.number)) and 0.0 < gamma < 1.0:  # else mdp_from_successors says what is wrong
        larger = "living_reward" if abs(living_reward) >= abs(goal_reward) else "goal_reward"
        validate_value_scale([living_reward, goal_reward], float(gamma), name=larger)
    goal_states = cells_to_states(goal, rows, cols, "goal")
    start_states = cells_to_states(start, rows, cols, "start")
    if goal_states.size == 0:
        raise ValueError("goal must name at least one cell")
    if start_states.size == 0:
        raise ValueError("start must name at least one cell")

    n_states = rows * cols
    row_of, col_of = np.divmod(np.arange(n_states), cols)

    def move(action):
        new_row = np.clip(row_of + ACTION_OFFSETS[action, 0], 0, rows - 1)
        new_col = np.clip(col_of + ACTION_OFFSETS[action, 1], 0, cols - 1)
        return new_row * cols + new_col

    next_state = np.zeros((n_states, 4, 3), dtype=np.int64)
    prob = np.zeros((n_states, 4, 3))
    for action in range(4):
        side_a, side_b = _PERPENDICULAR[action]
        next_state[:, action] = np.stack([move(action), move(side_a), move(side_b)], axis=-1)
        prob[:, action] = (1.0 - slip, slip / 2.0, slip / 2.0)
    terminal = np.zeros(n_states, dtype=bool)
    terminal[goal_states] = True
    # Goals are absorbing: every action stays put (the planner ignores their rows anyway).
    next_state[terminal] = np.arange(n_states)[terminal, None, None]
    prob[terminal] = (1.0, 0.0, 0.0)
    rewards = np.full(n_states, float(living_reward))
    rewards[goal_states] = float(goal_reward)
    mdp = mdp_from_successors(next_state, prob, rewards, terminal, gamma)

    constraint_mask = None
    if true_constraints is not None:
        constraint_mask = np.zeros(n_states, dtype=bool)
        constraint_mask[cells_to_states(true_constraints, rows, cols, "true_constraints")] = True
    return Environment(
        mdp=mdp,
        start_states=start_states,
        grid_shape=(rows, cols),
        true_constraints=constraint_mask,
        true_penalty=_validate_true_penalty(true_penalty, float(mdp.gamma)),
    )


def _finite_number(value, name: str) -> float:
    """``value`` as a float; ValueError naming ``name`` unless it is one finite real number."""
    if isinstance(value, int) and not isinstance(value, bool):
        try:
            number = float(value)
        except OverflowError:  # an integer beyond float64
            number = float("inf")
    else:
        # Strings and booleans convert to floats, but "0.1" or True is a mistake here.
        try:
            array = np.asarray(value)
        except ValueError:  # ragged nested lists
            array = np.asarray(None)
        if array.shape != () or array.dtype.kind not in "iuf":
            raise ValueError(f"{name} must be a number, got {value!r:.80}")
        number = float(array)
    if not np.isfinite(number):
        raise ValueError(f"{name} must be finite, got {value!r:.80}")
    return number


def _validate_true_penalty(true_penalty, gamma: float):
    if true_penalty is None:
        return None
    value = _finite_number(true_penalty, "true_penalty")
    if not np.isfinite(value) or value > 0:
        raise ValueError(f"true_penalty must be finite and <= 0, got {true_penalty}")
    validate_value_scale([value], gamma, name="true_penalty")
    return value


def paper_gridworld(slip: float = 0.1, gamma: float = 0.95) -> Environment:
    """The paper's Figure 1 setting: 8 x 10, goal (0, 0), start (7, 9), 6 constraints, r_p = -10."""
    return gridworld(
        8,
        10,
        goal=[(0, 0)],
        start=[(7, 9)],
        slip=slip,
        gamma=gamma,
        true_constraints=PAPER_CONSTRAINT_CELLS,
        true_penalty=-10.0,
    )
