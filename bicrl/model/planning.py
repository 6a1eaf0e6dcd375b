"""Value iteration on a :class:`~bicrl.model.mdp.TabularMDP` with state rewards.

The Bellman backup used everywhere in bicrl is

    Q(s, a) = R'(s) + gamma * sum_k prob[s, a, k] * V(next_state[s, a, k])    (s non-terminal)
    Q(s, a) = R'(s)                                                            (s terminal)
    V(s)    = max_a Q(s, a)

with ``R'`` the constrained reward of :func:`constrained_rewards`. Every solver here also
takes a reward table ``R'(s, a)`` of shape (S, A) in place of ``R'(s)`` (state-action
constraints, :mod:`bicrl.model.state_actions`): ``R'(s)`` is then ``R'(s, a)`` in the
backup of action ``a``, and a state reward is the table whose columns are all equal. Value iteration
stops when the sup-norm Bellman residual ``max_s |V_new(s) - V(s)|`` falls to
``tolerance * (1 + max_s |V(s)|)`` (a relative tolerance, so that float32 can reach
it at any reward scale); the error of ``V`` is then at most ``gamma / (1 - gamma)``
times that residual. It accepts a warm start (any initial ``V`` converges, the
backup being a gamma-contraction): the sampler passes the value function of its
current state, which cuts the number of sweeps several-fold after a one-state change.

A sweep reads the transitions in the layout of :func:`transition_table`: one 1-D gather
of ``S`` values per successor slot, which XLA fuses with the multiply-adds and the max
over actions into one loop (an ``(S, A, K)`` gather ran at ~5 ns an element on CPU), with
the successors of all actions of a state merged into one list when that saves work (a
gridworld's 4 actions x 3 successors reach 4 states).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from bicrl.model.mdp import TabularMDP

__all__ = [
    "TransitionTable",
    "ValueIterationResult",
    "bellman_q_values",
    "bellman_sweep",
    "constrained_rewards",
    "convergence_threshold",
    "default_tolerance",
    "initial_values_of",
    "transition_table",
    "value_iteration",
    "DEFAULT_MAX_ITERATIONS",
]

DEFAULT_MAX_ITERATIONS = 20_000


class ValueIterationResult(NamedTuple):
    """Output of :func:`value_iteration`.

    Attributes
    ----------
    values : Array, shape (S,)
        The value function ``V`` after the last sweep.
    q_values : Array, shape (S, A)
        ``Q`` computed from the value function before the last sweep (so that
        ``values == max(q_values, axis=1)`` on non-terminal states).
    iterations : Array, shape (), int32
        Number of Bellman sweeps done.
    residual : Array, shape ()
        Sup-norm change of ``V`` in the last sweep.
    converged : Array, shape (), bool
        Whether the residual reached the tolerance before ``max_iterations``.
        A caller must not trust ``values`` or ``q_values`` when this is False.
    """

    values: jnp.ndarray
    q_values: jnp.ndarray
    iterations: jnp.ndarray
    residual: jnp.ndarray
    converged: jnp.ndarray


def constrained_rewards(rewards, constraints, penalty):
    """The constrained reward ``R'(s) = penalty if constraints[s] else rewards[s]``.

    This is the reward of the paper's experiments: a constraint state's nominal reward
    is *replaced* by the penalty ``r_p`` (not added to it), so that a plain MDP solver
    gives the Lagrangian policy of the CMDP for any ``(C, r_p)``.

    Parameters
    ----------
    rewards : Array, shape (S,)
    constraints : Array, shape (S,), int or bool
    penalty : Array, shape ()

    Returns
    -------
    Array, shape (S,)
    """
    return jnp.where(constraints.astype(bool), penalty, rewards).astype(rewards.dtype)


class TransitionTable(NamedTuple):
    """The transitions laid out for the planner's sweep (:func:`transition_table`).

    ``Q(s, a) = R'(s) + discount(s) * sum_n weights[a, n, s] * V(successors[g, n, s])``
    with ``g = 0`` when the successor lists are shared by all actions (``G = 1``) and
    ``g = a`` otherwise (``G = A``). State-major ``(.., S)`` rows make each term one
    1-D gather of ``S`` values, which XLA fuses with the multiply-adds and the max over
    actions into a single loop; the ``(S, A, K)`` gather it replaces ran 6-20 times slower
    on CPU (benchmarks/README.md).

    Attributes
    ----------
    successors : Array, shape (G, N, S), int32
    weights : Array, shape (A, N, S), float
    """

    successors: jnp.ndarray
    weights: jnp.ndarray


# Shared-successor tables of concrete MDPs (built on the host once): (next_state, prob, table).
_SHARED_TABLES: list = []
_SHARED_TABLES_KEPT = 8
# Beyond this many gather-and-multiply terms per sweep the unrolled sweep would compile
# slowly; the planner then gathers all (G, N, S) successor values at once instead.
MAX_UNROLLED_TERMS = 512


def transition_table(mdp: TabularMDP) -> TransitionTable:
    """The planner's layout of ``mdp``'s transitions (see :class:`TransitionTable`).

    When ``next_state`` and ``prob`` are concrete arrays (not traced: the sampler's case,
    whose MDP is a constant of the compiled loop), the successors of all actions of a
    state are merged into one list, built once on the host and cached, if that means
    fewer terms: a gridworld's 4 actions x 3 successors share 4 states, so a sweep does
    4 gathers instead of 12. Traced transitions (differentiated, or vmapped over MDPs)
    use the per-action lists, transposed in the graph. The two layouts sum the same
    terms in a different order (results agree to rounding).

    Parameters
    ----------
    mdp : TabularMDP

    Returns
    -------
    TransitionTable
    """
    next_state, prob = mdp.next_state, mdp.prob
    concrete = not isinstance(next_state, jax.core.Tracer) and not isinstance(prob, jax.core.Tracer)
    if concrete:
        cached = next((table for ns, pr, table in _SHARED_TABLES if ns is next_state and pr is prob), False)
        if cached is False:
            cached = _shared_successor_table(np.asarray(next_state), np.asarray(prob))
            _SHARED_TABLES.append((next_state, prob, cached))
            del _SHARED_TABLES[:-_SHARED_TABLES_KEPT]
        if cached is not None:
            # Kept as numpy, made a JAX array here: inside a trace it becomes a constant of
            # that trace (a cached JAX array made in one trace would leak into the next).
            successors, weights = cached
            return TransitionTable(jnp.asarray(successors), jnp.asarray(weights, dtype=jnp.asarray(prob).dtype))
    return TransitionTable(jnp.transpose(next_state, (1, 2, 0)), jnp.transpose(prob, (1, 2, 0)))


def _shared_successor_table(next_state: np.ndarray, prob: np.ndarray):
    """``(successors (1, N, S), weights (A, N, S))`` merging each state's actions, or None if no cheaper."""
    n_states, n_actions, n_successors = next_state.shape
    flat = next_state.reshape(n_states, -1).astype(np.int64)
    flat_prob = prob.reshape(n_states, -1)
    # Zero-probability entries (padding) get the sentinel n_states and sort last.
    keyed = np.sort(np.where(flat_prob > 0, flat, n_states), axis=1)
    is_first = np.ones(keyed.shape, bool)
    is_first[:, 1:] = keyed[:, 1:] != keyed[:, :-1]
    is_first &= keyed < n_states
    counts = is_first.sum(axis=1)
    width = max(int(counts.max(initial=0)), 1)
    # Cost in gathers and multiply-adds, shared lists vs per-action lists.
    if width * (n_actions + 1) >= 2 * n_actions * n_successors:
        return None
    rank = np.cumsum(is_first, axis=1) - 1
    rows, columns = np.nonzero(is_first)
    successors = np.zeros((n_states, width), np.int64)
    successors[rows, rank[rows, columns]] = keyed[rows, columns]
    # Where each (s, a, k) successor sits in its state's merged list.
    positions = np.zeros(flat.shape, np.int64)
    for slot in range(width):
        positions = np.where((successors[:, slot : slot + 1] == flat) & (slot < counts[:, None]), slot, positions)
    weights = np.zeros((n_states, n_actions, width), np.float64)
    state_index, entry = np.nonzero(flat_prob > 0)
    np.add.at(
        weights, (state_index, entry // n_successors, positions[state_index, entry]), flat_prob[state_index, entry]
    )
    return successors.T[None].astype(np.int32), np.transpose(weights, (1, 2, 0))


def _action_values(mdp: TabularMDP, table: TransitionTable, rewards, values):
    """``[Q(., a) for a]``: the Bellman backup, one (S,) array per action."""
    n_groups, width, _ = table.successors.shape
    n_actions = table.weights.shape[0]
    if n_actions * width > MAX_UNROLLED_TERMS:
        gathered = values[table.successors]  # (G, N, S)
        expected = jnp.sum(table.weights * gathered, axis=1)  # (A, S)
        return [_backup(mdp, rewards, expected[a], a) for a in range(n_actions)]
    # promise_in_bounds: ids were checked when the MDP was built; no clamp in the loop.
    gathered = [
        [values.at[table.successors[g, n]].get(mode="promise_in_bounds") for n in range(width)] for g in range(n_groups)
    ]
    q_values = []
    for a in range(n_actions):
        row = gathered[0 if n_groups == 1 else a]
        expected = table.weights[a, 0] * row[0]
        for n in range(1, width):
            expected = expected + table.weights[a, n] * row[n]
        q_values.append(_backup(mdp, rewards, expected, a))
    return q_values


def _backup(mdp: TabularMDP, rewards, expected_next_value, action: int):
    # A reward table (S, A) gives each action its own column; a state reward (S,) is the
    # same for every action (the arrays, and so the state case's draws, as before).
    reward = rewards if rewards.ndim == 1 else rewards[:, action]
    # where, not a zero discount: a terminal state's Q is its reward exactly, whatever V.
    return reward + jnp.where(mdp.terminal, 0.0, mdp.gamma * expected_next_value)


def initial_values_of(rewards):
    """The default warm start: ``rewards`` (S,), or a table's best reward per state ``max_a R'(s, a)``.

    Either is exact on terminal states (their ``V`` is their best reward).
    """
    return rewards if rewards.ndim == 1 else jnp.max(rewards, axis=1)


def bellman_q_values(mdp: TabularMDP, rewards, values, table: TransitionTable | None = None):
    """One Bellman backup ``Q = R' + gamma * P V`` (no future for terminal states).

    Parameters
    ----------
    mdp : TabularMDP
    rewards : Array, shape (S,) or (S, A)
        State rewards, or a reward per state and action.
    values : Array, shape (S,)
    table : TransitionTable, optional
        ``transition_table(mdp)``, when the caller has it already.

    Returns
    -------
    q_values : Array, shape (S, A)
    """
    table = transition_table(mdp) if table is None else table
    return jnp.stack(_action_values(mdp, table, rewards, values), axis=-1)


def default_tolerance(dtype) -> float:
    """Relative tolerance of :func:`value_iteration`: 1e-10 in float64, 1e-6 in float32."""
    return 1e-10 if jnp.dtype(dtype) == jnp.float64 else 1e-6


def bellman_sweep(mdp: TabularMDP, rewards, values, table: TransitionTable | None = None):
    """One sweep of value iteration: ``(max_a Q, Q)`` with ``Q = bellman_q_values(mdp, rewards, values)``.

    Parameters
    ----------
    mdp, rewards, values, table
        As in :func:`bellman_q_values`.

    Returns
    -------
    new_values : Array, shape (S,)
    q_values : Array, shape (S, A)
    """
    table = transition_table(mdp) if table is None else table
    q_values = _action_values(mdp, table, rewards, values)
    return functools.reduce(jnp.maximum, q_values), jnp.stack(q_values, axis=-1)


def _max_action_value(mdp: TabularMDP, table: TransitionTable, rewards, values):
    """``max_a Q(., a)`` without forming ``Q``: the value-iteration loop's sweep."""
    return functools.reduce(jnp.maximum, _action_values(mdp, table, rewards, values))


def convergence_threshold(values, tolerance: float):
    """The residual at which value iteration stops: ``tolerance * (1 + max_s |V(s)|)``."""
    return tolerance * (1.0 + jnp.max(jnp.abs(values)))


def value_iteration(
    mdp: TabularMDP,
    rewards,
    initial_values=None,
    tolerance: float | None = None,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    table: TransitionTable | None = None,
) -> ValueIterationResult:
    """Solve ``V = max_a Q(., a)`` by value iteration, optionally warm-started.

    Jit- and vmap-able (``tolerance`` and ``max_iterations`` are static). Under
    ``vmap`` the loop runs until the slowest member converges.

    Parameters
    ----------
    mdp : TabularMDP
    rewards : Array, shape (S,) or (S, A)
        State rewards to plan with (typically :func:`constrained_rewards`), or a reward
        per state and action (:func:`~bicrl.model.state_actions.constrained_action_rewards`).
    initial_values : Array, shape (S,), optional
        Warm start; defaults to ``rewards`` (``max_a R'(s, a)`` for a table; exact on
        terminal states).
    tolerance : float, optional
        Relative sup-norm residual at which to stop; :func:`default_tolerance` of the
        reward dtype by default.
    max_iterations : int
        Sweeps after which to give up; ``converged`` is then False.
    table : TransitionTable, optional
        ``transition_table(mdp)``, when the caller has it already.

    Returns
    -------
    ValueIterationResult
    """
    rewards = jnp.asarray(rewards)
    if tolerance is None:
        tolerance = default_tolerance(rewards.dtype)
    values = initial_values_of(rewards) if initial_values is None else jnp.asarray(initial_values, rewards.dtype)

    table = transition_table(mdp) if table is None else table

    # The loop carries V only (Q, an (S, A) array, is formed once after it, from the
    # value function before the last sweep).
    def not_done(carry):
        _, values, iteration, residual = carry
        return (residual > convergence_threshold(values, tolerance)) & (iteration < max_iterations)

    def body(carry):
        _, values, iteration, _ = carry
        new_values = _max_action_value(mdp, table, rewards, values)
        return values, new_values, iteration + 1, jnp.max(jnp.abs(new_values - values))

    first_values = _max_action_value(mdp, table, rewards, values)
    carry = (values, first_values, jnp.asarray(1, jnp.int32), jnp.max(jnp.abs(first_values - values)))
    previous_values, values, iterations, residual = lax.while_loop(not_done, body, carry)
    q_values = bellman_q_values(mdp, rewards, previous_values, table)
    converged = residual <= convergence_threshold(values, tolerance)
    return ValueIterationResult(values, q_values, iterations, residual, converged)
