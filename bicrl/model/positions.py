"""Continuous ``(x, y)`` trajectories as state-action pairs of the point-mass MDP.

Recorded trajectories (such as the human navigation data) give positions only; the
actions are recovered here, with the conventions of :mod:`bicrl.model.pointmass`.

Rule of :func:`positions_to_demonstrations`, for a trajectory ``p_0, ..., p_{T-1}``:

1. Each position maps to its nearest grid state ``s_t``.
2. Each step ``t -> t + 1`` gives the pair ``(s_t, a_t)``, where ``a_t`` is the action whose
   successor's grid point is nearest (Euclidean) to the observed ``p_{t+1}``. Among actions
   with that successor (interchangeable in a deterministic MDP: equal Q-values, equal
   likelihood) the one whose nominal displacement is nearest to the grid displacement
   ``s_t -> successor`` is taken, then the lowest action id. (On a 12 x 12 grid, spacing
   ``1/11 ~ 0.091``, speeds 0.08 and 0.12 both move one cell: 0.08 is taken along the
   axes, 0.12 on the diagonals, whose grid step is ``sqrt(2)/11 ~ 0.129``; of the 8
   headings of a speed that always stays put, heading 0.) Where ``s_{t+1}`` is reachable
   in one step, the pair depends on ``(s_t, s_{t+1})`` only, not on the noise of ``p_{t+1}``.
3. A step that leaves the cell (``s_{t+1} != s_t``) is matched among the actions that
   leave ``s_t`` only. A step longer than the fastest action (or in a direction no
   action reaches) is matched to the best action anyway, one pair; the next pair then
   starts from the observed ``s_{t+1}``, not from that action's successor.
4. A step that stays in the cell (``s_{t+1} == s_t``, common when the grid is coarse for
   the sampling rate) is dropped by default (``repeated_states="drop"``): on a coarse
   grid it reflects the sampling, not a choice to stand still, and as a pair it would
   read as a deliberate, costly self-loop. With ``repeated_states="stay"`` it becomes the
   pair ``(s_t, stay action)`` where ``s_t`` has a self-loop action, and is dropped where
   it has none.
5. The trajectory ends at its first terminal (goal) state, which contributes no pair (as
   in :func:`~bicrl.model.demonstrations.simulate_boltzmann_demonstrations`); the last
   position contributes no pair either.

Position files are read by :func:`bicrl.io.read_position_files`.
"""

from __future__ import annotations

import numpy as np

from bicrl.model.demonstrations import Demonstrations, make_demonstrations
from bicrl.model.pointmass import PointMassEnvironment, nearest_grid_states

__all__ = ["positions_to_demonstrations"]

_REPEATED_STATES = ("drop", "stay")
# Nominal-displacement mismatches are rounded before comparing, so that values equal up to floating-point
# error (e.g. the 8 headings of a speed that always stays put) tie exactly and the lowest id wins.
_DECIMALS = 12


def positions_to_demonstrations(
    trajectories, environment: PointMassEnvironment, *, repeated_states: str = "drop"
) -> Demonstrations:
    """Recover state-action pairs from continuous trajectories (rule in the module docstring).

    Parameters
    ----------
    trajectories : sequence of array_like, each shape (T_i, 2)
        Positions ``(x, y)`` inside ``environment.bounds``, in time order, ``T_i >= 1``.
    environment : PointMassEnvironment
        From :func:`~bicrl.model.pointmass.pointmass`.
    repeated_states : {"drop", "stay"}
        What a step within one grid cell gives: nothing, or a self-loop pair.

    Returns
    -------
    Demonstrations
        Pairs in time order; ``trajectory`` is the index into ``trajectories`` (a
        trajectory giving no pair leaves its id unused).

    Raises
    ------
    ValueError
        On a bad trajectory (named by its index: wrong shape, empty, non-finite, outside the
        environment's bounds), a bad ``environment`` or ``repeated_states``, or if no pair results.
    """
    if not isinstance(environment, PointMassEnvironment):
        raise ValueError(
            f"environment must be a PointMassEnvironment (from bicrl.model.pointmass.pointmass), "
            f"got {type(environment).__name__}"
        )
    if repeated_states not in _REPEATED_STATES:
        raise ValueError(f"repeated_states must be one of {_REPEATED_STATES}, got {repeated_states!r}")
    if isinstance(trajectories, (str, bytes)) or not hasattr(trajectories, "__len__"):
        raise ValueError(f"trajectories must be a list of (T, 2) arrays, got {type(trajectories).__name__}")
    if len(trajectories) == 0:
        raise ValueError("trajectories is empty: at least one trajectory is needed")

    next_state = np.asarray(environment.mdp.next_state)[..., 0]  # deterministic: K = 1
    terminal = np.asarray(environment.mdp.terminal)
    positions = environment.positions
    displacement = environment.action_displacement
    states, actions, trajectory_ids = [], [], []
    for index, trajectory in enumerate(trajectories):
        xy = _validate_trajectory(trajectory, index, environment.bounds)
        state_t, action_t = _trajectory_pairs(
            xy, environment.n_grid, environment.bounds, next_state, terminal, positions, displacement, repeated_states
        )
        states.append(state_t)
        actions.append(action_t)
        trajectory_ids.append(np.full(state_t.size, index))
    state = np.concatenate(states)
    if state.size == 0:
        raise ValueError(
            "trajectories give no state-action pairs: each one starts in a goal state or never leaves its "
            f"first cell of the {environment.n_grid} x {environment.n_grid} grid"
        )
    return make_demonstrations(
        state,
        np.concatenate(actions),
        np.concatenate(trajectory_ids),
        n_states=environment.mdp.n_states,
        n_actions=environment.mdp.n_actions,
    )


def _validate_trajectory(trajectory, index: int, bounds: np.ndarray) -> np.ndarray:
    name = f"trajectories[{index}]"
    try:
        xy = np.asarray(trajectory, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a numeric (T, 2) array") from error
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"{name} must have shape (T, 2), got {xy.shape}")
    if xy.shape[0] == 0:
        raise ValueError(f"{name} is empty: a trajectory needs at least one position")
    lower, upper = np.asarray(bounds, dtype=np.float64)
    bad = ~np.all(np.isfinite(xy) & (xy >= lower) & (xy <= upper), axis=1)
    if np.any(bad):
        row = int(np.argmax(bad))
        where = (
            "[0, 1]^2"
            if np.all(lower == 0) and np.all(upper == 1)
            else f"the bounds {[lower.tolist(), upper.tolist()]}"
        )
        raise ValueError(f"{name} position {row} {xy[row].tolist()} is not finite or outside {where}")
    return xy


def _trajectory_pairs(xy, n_grid, bounds, next_state, terminal, positions, displacement, repeated_states):
    """``(state, action)`` arrays of one trajectory, shape (n_pairs,) each."""
    grid_state = nearest_grid_states(xy, n_grid, bounds)
    terminal_steps = np.flatnonzero(terminal[grid_state])
    end = terminal_steps[0] if terminal_steps.size else grid_state.size - 1
    state = grid_state[:end]  # s_t for the steps t -> t + 1 that count
    if state.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    observed_next = xy[1 : end + 1]
    moved = grid_state[1 : end + 1] != state

    successor = next_state[state]  # (n, A)
    leaves = successor != state[:, None]
    # A move is matched among the actions that leave the cell; a repeat among the self-loops.
    candidate = np.where(moved[:, None], leaves, ~leaves)
    miss = np.linalg.norm(positions[successor] - observed_next[:, None, :], axis=-1)
    grid_step = positions[successor] - positions[state][:, None, :]
    mismatch = np.round(np.linalg.norm(displacement[None] - grid_step, axis=-1), _DECIMALS)
    n_actions = successor.shape[1]
    # Lexicographic minimum over (not a candidate, miss, mismatch, action id); the id breaks exact ties.
    order = np.lexsort((np.broadcast_to(np.arange(n_actions), successor.shape), mismatch, miss, ~candidate), axis=-1)
    action = order[:, 0]
    keep = candidate[np.arange(state.size), action]
    if repeated_states == "drop":
        keep &= moved
    return state[keep], action[keep]
