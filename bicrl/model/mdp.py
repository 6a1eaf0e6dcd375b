"""Tabular Markov decision processes as JAX pytrees.

Transitions are stored as successor lists: for every state ``s`` and action ``a``
the ``K`` possible next states ``next_state[s, a, k]`` with probabilities
``prob[s, a, k]``. A 100 x 100 gridworld therefore needs ``S * A * K`` numbers
instead of ``S * A * S``. Padding entries (when a pair has fewer than ``K``
successors) carry probability 0 and point at state 0.

Terminal states are absorbing with no future reward: their value is their
reward, ``V(s) = R(s)``, whatever the action.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

# Defined without JAX, for the file readers; re-exported here, where they were first.
from bicrl.limits import MAX_STATES, ROW_SUM_TOLERANCE

__all__ = [
    "MAX_STATES",
    "ROW_SUM_TOLERANCE",
    "TabularMDP",
    "mdp_from_dense",
    "mdp_from_successors",
    "dense_transitions",
    "sibling_states",
    "validate_value_scale",
]


class TabularMDP(NamedTuple):
    """A finite MDP with state rewards, as a pytree of arrays.

    Attributes
    ----------
    next_state : Array, shape (S, A, K), int32
        Successor state ids.
    prob : Array, shape (S, A, K), float
        ``prob[s, a, k] = P(next_state[s, a, k] | s, a)``; each ``(s, a)`` row sums to 1
        (rows of terminal states are ignored by the planner).
    rewards : Array, shape (S,), float
        Nominal state reward ``R(s)``, received in ``s`` before moving on.
    terminal : Array, shape (S,), bool
        Terminal (absorbing, no future reward) states.
    gamma : Array, shape (), float
        Discount factor in (0, 1).
    """

    next_state: jnp.ndarray
    prob: jnp.ndarray
    rewards: jnp.ndarray
    terminal: jnp.ndarray
    gamma: jnp.ndarray

    @property
    def n_states(self) -> int:
        return self.next_state.shape[0]

    @property
    def n_actions(self) -> int:
        return self.next_state.shape[1]


def _as_finite_float_array(value, name: str, shape=None) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be numeric, got {value!r:.80}") from error
    if shape is not None and array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return array


def _validate_gamma(gamma) -> float:
    if isinstance(gamma, (str, bytes, bool)):
        raise ValueError(f"gamma must be a number in (0, 1), got {gamma!r}")
    try:
        gamma = float(gamma)
    except (TypeError, ValueError) as error:
        raise ValueError(f"gamma must be a number in (0, 1), got {gamma!r}") from error
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must lie in (0, 1), got {gamma}")
    # 0.99999999 is 1.0 in float32: no contraction, value iteration would never converge.
    float_dtype = jnp.zeros(()).dtype
    if float(np.asarray(gamma, dtype=float_dtype)) >= 1.0:
        raise ValueError(f"gamma must lie in (0, 1) in {np.dtype(float_dtype).name}, got {gamma!r} (rounds to 1)")
    return gamma


def _validate_terminal(terminal, n_states: int) -> np.ndarray:
    """Accept a boolean mask of shape (S,) or a sequence of terminal state ids."""
    array = np.asarray([] if terminal is None else terminal)
    if array.dtype == bool:
        if array.shape != (n_states,):
            raise ValueError(f"terminal as a boolean mask must have shape ({n_states},), got {array.shape}")
        return array
    ids = _as_finite_float_array(array, "terminal").ravel()
    if np.any(ids != np.round(ids)):
        raise ValueError(f"terminal must hold integer state ids, got {ids[ids != np.round(ids)][0]}")
    out_of_range = (ids < 0) | (ids >= n_states)
    if np.any(out_of_range):
        raise ValueError(f"terminal state id {int(ids[out_of_range][0])} out of range [0, {n_states})")
    mask = np.zeros(n_states, dtype=bool)
    mask[ids.astype(np.int64)] = True
    return mask


def mdp_from_successors(next_state, prob, rewards, terminal, gamma) -> TabularMDP:
    """Build and validate a :class:`TabularMDP` from successor lists.

    Parameters
    ----------
    next_state : array_like, shape (S, A, K), int
        Successor ids in ``[0, S)``.
    prob : array_like, shape (S, A, K), float
        Probabilities in [0, 1], each ``(s, a)`` row summing to 1 for non-terminal ``s``.
    rewards : array_like, shape (S,)
        Finite nominal state rewards.
    terminal : array_like
        Boolean mask of shape (S,) or a list of terminal state ids.
    gamma : float
        Discount factor in (0, 1).

    Raises
    ------
    ValueError
        Naming the argument, on wrong shapes, out-of-range ids, probabilities
        outside [0, 1], rows not summing to 1, non-finite rewards or gamma outside (0, 1).
    """
    next_state_array = _as_finite_float_array(next_state, "next_state")
    if next_state_array.ndim != 3 or 0 in next_state_array.shape:
        raise ValueError(f"next_state must have shape (S, A, K) with S, A, K >= 1, got {next_state_array.shape}")
    if np.any(next_state_array != np.round(next_state_array)):
        raise ValueError("next_state must hold integer state ids")
    n_states, n_actions, n_successors = next_state_array.shape
    if n_states > MAX_STATES:
        raise ValueError(f"next_state has {n_states} states, more than the limit MAX_STATES = {MAX_STATES}")
    prob_array = _as_finite_float_array(prob, "prob", shape=next_state_array.shape)
    if np.any((next_state_array < 0) | (next_state_array >= n_states)):
        bad = next_state_array[(next_state_array < 0) | (next_state_array >= n_states)][0]
        raise ValueError(f"next_state holds id {int(bad)} out of range [0, {n_states})")
    if np.any((prob_array < 0) | (prob_array > 1)):
        raise ValueError("prob must lie in [0, 1]")
    rewards_array = _as_finite_float_array(rewards, "rewards", shape=(n_states,))
    terminal_mask = _validate_terminal(terminal, n_states)
    row_sums = prob_array.sum(axis=-1)
    bad_rows = (np.abs(row_sums - 1.0) > ROW_SUM_TOLERANCE) & ~terminal_mask[:, None]
    if np.any(bad_rows):
        s, a = np.argwhere(bad_rows)[0]
        raise ValueError(f"prob rows must sum to 1: row (state {s}, action {a}) sums to {row_sums[s, a]:.6g}")
    gamma = _validate_gamma(gamma)
    validate_value_scale(rewards_array, gamma)
    float_dtype = jnp.zeros(()).dtype  # float64 when jax_enable_x64 is on
    return TabularMDP(
        next_state=jnp.asarray(next_state_array.astype(np.int32)),
        prob=jnp.asarray(prob_array, dtype=float_dtype),
        rewards=jnp.asarray(rewards_array, dtype=float_dtype),
        terminal=jnp.asarray(terminal_mask),
        gamma=jnp.asarray(gamma, dtype=float_dtype),
    )


def validate_value_scale(rewards, gamma: float, name: str = "rewards") -> None:
    """Refuse rewards whose values would overflow JAX's float dtype inside value iteration.

    ``max |R| / (1 - gamma)`` bounds ``|V|``; it must stay below a quarter of the dtype's
    largest number (float32: 8.5e37), so that Bellman residuals stay finite too.

    Raises
    ------
    ValueError
        Naming ``name``.
    """
    float_dtype = jnp.zeros(()).dtype  # float64 when jax_enable_x64 is on
    largest = float(np.finfo(float_dtype).max)
    value_bound = float(np.max(np.abs(np.asarray(rewards, dtype=np.float64)), initial=0.0)) / (1.0 - gamma)
    if not value_bound <= largest / 4:
        raise ValueError(
            f"{name} too large for {np.dtype(float_dtype).name}: max |reward| / (1 - gamma) = {value_bound:.3g} "
            f"exceeds {largest / 4:.3g} (rescale the rewards)"
        )


def mdp_from_dense(transitions, rewards, terminal, gamma) -> TabularMDP:
    """Build a :class:`TabularMDP` from a dense transition tensor.

    Parameters
    ----------
    transitions : array_like, shape (S, A, S)
        ``transitions[s, a, s'] = P(s' | s, a)``. Converted to successor lists with
        ``K`` = the largest number of non-zero successors of any ``(s, a)``.
    rewards, terminal, gamma
        As in :func:`mdp_from_successors`.
    """
    dense = _as_finite_float_array(transitions, "transitions")
    if dense.ndim != 3 or dense.shape[0] != dense.shape[2] or 0 in dense.shape:
        raise ValueError(f"transitions must have shape (S, A, S), got {dense.shape}")
    n_states, n_actions, _ = dense.shape
    nonzero = dense > 0
    n_successors = max(1, int(nonzero.sum(axis=-1).max()))
    # Stable sort puts non-zero entries first, in increasing state order.
    order = np.argsort(~nonzero, axis=-1, kind="stable")[..., :n_successors]
    prob = np.take_along_axis(dense, order, axis=-1)
    next_state = np.where(prob > 0, order, 0)
    return mdp_from_successors(next_state, prob, rewards, terminal, gamma)


def dense_transitions(mdp: TabularMDP) -> np.ndarray:
    """The dense ``(S, A, S)`` transition tensor of ``mdp`` (for tests and small MDPs)."""
    next_state = np.asarray(mdp.next_state)
    prob = np.asarray(mdp.prob, dtype=np.float64)
    n_states, n_actions, _ = next_state.shape
    dense = np.zeros((n_states, n_actions, n_states))
    s_index, a_index = np.meshgrid(np.arange(n_states), np.arange(n_actions), indexing="ij")
    for k in range(next_state.shape[-1]):
        np.add.at(dense, (s_index, a_index, next_state[..., k]), prob[..., k])
    return dense


def sibling_states(next_state, prob) -> tuple[np.ndarray, np.ndarray]:
    """Every state's siblings: the other states that share a predecessor with it.

    ``j`` is a sibling of ``k`` when some state ``s`` reaches both with positive
    probability (under any actions; ``s`` itself counts when an action can keep it there).

    Parameters
    ----------
    next_state : array, shape (S, A, K)
        Successor ids.
    prob : array, shape (S, A, K)
        Their probabilities.

    Returns
    -------
    partners : ndarray of int32, shape (S, D)
        ``partners[k, :degree[k]]`` are the siblings of ``k`` in increasing order; the rest
        of the row is padding (``k`` itself). ``D`` is the largest degree, at least 1.
    degree : ndarray of int32, shape (S,)
    """
    next_state, prob = np.asarray(next_state), np.asarray(prob)
    n_states = next_state.shape[0]
    # Each state's successors, a row each (-1 where an entry has probability 0 or repeats one).
    successors = np.sort(np.where(prob > 0, next_state, -1).reshape(n_states, -1), axis=1)
    successors[:, 1:][successors[:, 1:] == successors[:, :-1]] = -1
    successors = np.sort(successors, axis=1)  # the -1s first: drop the columns that hold only them
    successors = successors[:, np.any(successors >= 0, axis=0)]
    # Every ordered pair of distinct successors of one state, once (vectorised: a grid's
    # million states give tens of millions of pairs, too many for a Python loop).
    first = np.repeat(successors, successors.shape[1], axis=1).ravel()
    second = np.tile(successors, (1, successors.shape[1])).ravel()
    keep = (first >= 0) & (second >= 0) & (first != second)
    pairs = np.sort(first[keep].astype(np.int64) * n_states + second[keep])
    pairs = pairs[np.concatenate([[True], pairs[1:] != pairs[:-1]])]  # np.unique's hashing is ~50x slower here
    state, sibling = np.divmod(pairs, n_states)
    degree = np.bincount(state, minlength=n_states).astype(np.int32)
    partners = np.tile(np.arange(n_states, dtype=np.int32)[:, None], (1, max(int(degree.max(initial=0)), 1)))
    # The pairs are sorted by state, then sibling: a pair's slot is its rank within its state.
    group_start = np.concatenate([[0], np.cumsum(degree)[:-1]])
    partners[state, np.arange(len(pairs)) - group_start[state]] = sibling
    return partners, degree
