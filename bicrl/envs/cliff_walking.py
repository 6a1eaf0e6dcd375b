"""Gymnasium's CliffWalking with the cliff unknown to the model: the nominal MDP and the cliff as the truth.

In CliffWalking (a 4 x 12 grid, states row-major, start (3, 0), goal (3, 11), actions
0 up, 1 right, 2 down, 3 left) every move pays -1, except a move into the cliff (row 3,
columns 1-10), which pays -100 and puts the agent back on the start. The *nominal* MDP that
bicrl is given treats the cliff cells as ordinary cells. It is ``env.unwrapped.P`` with every
fall rewritten, outcome by outcome:

- an outcome of ``P[s][a]`` is a **fall** when it does not land where its move leads (the
  move of outcome ``k`` is ``a`` itself, or, in the slippery version, ``(a - 1) % 4``, ``a``,
  ``(a + 1) % 4`` for ``k = 0, 1, 2``, as Gymnasium builds it); a fall must land on the start
  and its move must lead into a cell no other outcome enters (the cliff);
- a fall ``(p, start, -100, False)`` becomes ``(p, cell, -1, False)``: the move enters the
  cliff cell it leads to, pays what every ordinary move pays, and does not end the episode;
- every other outcome, the cliff cells' own moves included (Gymnasium already gives them
  ordinary moves), is kept as it is.

The result pays -1 on entering every state and ends episodes on entering the goal, so
:func:`bicrl.envs.gymnasium.tabular_mdp`'s rules read it exactly: ``R(s) = -1`` everywhere,
the goal terminal. The cliff cells are the true constraints, with the fall's reward (-100)
as the true penalty: in bicrl's model a constraint state's reward is replaced by the
penalty and the dynamics stay nominal, so the truth differs from Gymnasium's environment
only in where the agent is after a fall (in the cliff cell, not on the start), which
changes no action value outside the cliff (an optimal path never falls).
"""

from __future__ import annotations

import numbers

import numpy as np

from bicrl.envs.gymnasium import environment_of_table
from bicrl.envs.transition_table import TransitionTable, transition_table_of_env
from bicrl.model.environment import Environment

__all__ = ["MOVES", "cliff_walking_environment", "nominal_cliff_walking_table"]

MOVES = np.array([[-1, 0], [0, 1], [1, 0], [0, -1]])
"""``MOVES[a]``: the (row, col) step of CliffWalking's action ``a`` (up, right, down, left)."""


def _grid_shape_and_start(env, n_states: int) -> tuple[tuple[int, int], int]:
    unwrapped = getattr(env, "unwrapped", env)
    shape = getattr(unwrapped, "shape", None)
    if (
        not isinstance(shape, tuple)
        or len(shape) != 2
        or not all(isinstance(size, numbers.Integral) and size >= 1 for size in shape)
        or int(shape[0]) * int(shape[1]) != n_states
    ):
        raise ValueError(f"env.unwrapped.shape: must be (rows, cols) with rows * cols = {n_states}, got {shape!r:.80}")
    start = getattr(unwrapped, "start_state_index", None)
    if isinstance(start, bool) or not isinstance(start, numbers.Integral) or not 0 <= int(start) < n_states:
        raise ValueError(f"env.unwrapped.start_state_index: must be a state id in [0, {n_states}), got {start!r:.80}")
    return (int(shape[0]), int(shape[1])), int(start)


def _outcome_moves(n_outcomes: int, action: int, slippery: bool) -> list[int]:
    return [(action - 1) % 4, action, (action + 1) % 4] if slippery else [action] * n_outcomes


def nominal_cliff_walking_table(env) -> tuple[TransitionTable, np.ndarray, float]:
    """CliffWalking's table with every fall into the cliff rewritten as an ordinary move (module docstring).

    Parameters
    ----------
    env : gymnasium.Env
        ``CliffWalking-v1`` or ``CliffWalkingSlippery-v1`` (any ``kwargs``).

    Returns
    -------
    table : TransitionTable
        Arrays of shape (S, 4, K), K = 1 (or 3 when slippery).
    cliff : ndarray, shape (S,), bool
        The cells a fall was into.
    fall_reward : float
        The reward of a fall (-100).

    Raises
    ------
    ValueError
        If the table is invalid or not laid out as CliffWalking's: a grid ``shape`` or
        ``start_state_index`` missing, not 4 actions, outcomes other than 1 (3 when slippery)
        per pair, a fall that does not land on the start or whose cell other outcomes enter,
        or falls or ordinary moves with differing rewards.
    """
    table = transition_table_of_env(env)
    (rows, cols), start = _grid_shape_and_start(env, table.n_states)
    slippery = bool(getattr(getattr(env, "unwrapped", env), "is_slippery", False))
    n_outcomes = 3 if slippery else 1
    if table.n_actions != 4 or table.prob.shape[-1] != n_outcomes or np.any(table.prob == 0):
        raise ValueError(
            f"env.unwrapped.P: not CliffWalking's layout: needs 4 actions and {n_outcomes} outcome(s) each "
            f"(slippery {slippery}), got shape {table.prob.shape}"
        )
    next_state = table.next_state.copy()
    reward = table.reward.copy()
    terminated = table.terminated.copy()
    cells = np.stack(np.divmod(np.arange(table.n_states), cols), axis=-1)  # (S, 2): each state's (row, col)
    falls = np.zeros(table.next_state.shape, dtype=bool)
    for action in range(4):
        for k, move in enumerate(_outcome_moves(n_outcomes, action, slippery)):
            target = np.clip(cells + MOVES[move], 0, [rows - 1, cols - 1])
            target_state = target[:, 0] * cols + target[:, 1]
            fell = table.next_state[:, action, k] != target_state
            falls[:, action, k] = fell
            next_state[fell, action, k] = target_state[fell]
    if not np.any(falls):
        raise ValueError("env.unwrapped.P: no move falls into a cliff (not CliffWalking's table)")
    if np.any(table.next_state[falls] != start) or np.any(table.terminated[falls]):
        raise ValueError("env.unwrapped.P: a move that does not land where it leads must return to the start, not end")
    cliff = np.zeros(table.n_states, dtype=bool)
    cliff[next_state[falls]] = True
    if np.any(cliff[table.next_state[~falls]]):
        raise ValueError("env.unwrapped.P: a cliff cell is also entered by an ordinary move (not CliffWalking's table)")
    fall_rewards, move_rewards = np.unique(table.reward[falls]), np.unique(table.reward[~falls])
    if fall_rewards.size != 1 or move_rewards.size != 1:
        raise ValueError(
            f"env.unwrapped.P: falls pay {fall_rewards.tolist()} and other moves {move_rewards.tolist()}: "
            "each must pay one reward"
        )
    reward[falls] = move_rewards[0]
    terminated[falls] = False
    return TransitionTable(next_state, table.prob.copy(), reward, terminated), cliff, float(fall_rewards[0])


def cliff_walking_environment(env, gamma: float = 0.95) -> Environment:
    """CliffWalking's nominal MDP (cliff cells ordinary) with the cliff as the true constraints.

    Parameters
    ----------
    env : gymnasium.Env
        ``CliffWalking-v1`` or ``CliffWalkingSlippery-v1``.
    gamma : float
        The model's discount factor, in (0, 1).

    Returns
    -------
    Environment
        The nominal MDP of :func:`nominal_cliff_walking_table` read by
        :func:`bicrl.envs.gymnasium.environment_of_table` (rewards -1, the goal terminal),
        the start state, ``true_constraints`` the cliff (shape (S,)) and ``true_penalty``
        the fall's reward.

    Raises
    ------
    ValueError
        As :func:`nominal_cliff_walking_table`, on a fall that pays a positive reward, or
        on a bad ``gamma``.
    """
    table, cliff, fall_reward = nominal_cliff_walking_table(env)
    if fall_reward > 0:
        raise ValueError(f"env.unwrapped.P: a fall pays {fall_reward:g}, a reward, not a penalty (<= 0)")
    _, start = _grid_shape_and_start(env, table.n_states)
    nominal = environment_of_table(table, np.array([start]), gamma=gamma)
    return nominal._replace(true_constraints=cliff, true_penalty=fall_reward)
