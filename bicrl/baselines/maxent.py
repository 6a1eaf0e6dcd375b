"""The finite-horizon maximum-entropy trajectory model that GICI fits: backward and forward passes, in log space.

The demonstrator is modelled by the finite-horizon maximum-entropy trajectory distribution

    P(xi) = p0(s_0) exp(sum_t r(s_t)) prod_t P(s_{t+1} | s_t, a_t) / Z

over the trajectories ``xi`` of at most ``T`` (the horizon) transitions from the start
distribution ``p0``; a trajectory that reaches a terminal state stops there (collecting
the terminal reward once) and one still running after ``T`` transitions is cut. The
rewards are undiscounted state rewards ``r(s, a) = r(s)``. A state constraint set ``F``
removes every trajectory that visits ``F`` (``r(s) = -inf`` on ``F``) and renormalises.

The partition function comes from the backward pass, in log space,

    log Z_T(s) = r(s),
    log Z_t(s) = r(s)                                                     (s terminal)
    log Z_t(s) = r(s) + logsumexp_{a,k} [log prob[s, a, k] + log Z_{t+1}(next_state[s, a, k])],

with ``Z = sum_s p0(s) Z_0(s)``. A forward pass gives every candidate constraint's visit
probability at once, as the probability of the *first* visit summed over time (Scobee and
Sastry, Algorithm 1 specialised to state constraints).

The public functions take an MDP; the private passes take the host-side float64 tables
(:class:`_Tables`, built once) and are what :func:`bicrl.baselines.gici.gici` drives, one
greedy step after another.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bicrl.model.demonstrations import Demonstrations, validate_demonstrations
from bicrl.model.mdp import TabularMDP

__all__ = [
    "maxent_first_visit_probabilities",
    "maxent_log_partition",
    "maxent_trajectory_log_likelihoods",
]


class _Tables(NamedTuple):
    """Host-side float64 tables of an MDP for the max-ent passes."""

    next_state: np.ndarray  # (S, A, K)
    log_prob: np.ndarray  # (S, A, K), -inf on padding
    rewards: np.ndarray  # (S,)
    terminal: np.ndarray  # (S,) bool
    log_start: np.ndarray  # (S,), log p0
    predecessor: np.ndarray  # (S, D): predecessors s of s' (non-terminal s, padded with 0)
    log_predecessor_weight: np.ndarray  # (S, D): log sum_a P(s' | s, a), -inf on padding


def _logsumexp(values: np.ndarray, axis) -> np.ndarray:
    """``log(sum(exp(values)))`` along ``axis``, exact for all-``-inf`` slices (giving ``-inf``)."""
    shift = np.max(values, axis=axis, keepdims=True)
    shift = np.where(np.isfinite(shift), shift, 0.0)
    with np.errstate(divide="ignore"):
        total = np.log(np.sum(np.exp(values - shift), axis=axis, keepdims=True))
    return np.squeeze(total + shift, axis=axis)


def _tables(mdp: TabularMDP, start_states: np.ndarray) -> _Tables:
    next_state = np.asarray(mdp.next_state, dtype=np.int64)
    prob = np.asarray(mdp.prob, dtype=np.float64)
    terminal = np.asarray(mdp.terminal, dtype=bool)
    n_states = next_state.shape[0]
    with np.errstate(divide="ignore"):
        log_prob = np.log(prob)
        log_start = np.log(np.bincount(start_states, minlength=n_states) / start_states.size)
    # Edges s -> s' of the forward pass, merged over actions and successor slots. Terminal
    # states have none: a trajectory stops there.
    live = (prob > 0) & ~terminal[:, None, None]
    source = np.broadcast_to(np.arange(n_states)[:, None, None], next_state.shape)[live]
    edge_id, edge_index = np.unique(source * n_states + next_state[live], return_inverse=True)
    edge_weight = np.bincount(edge_index, weights=prob[live], minlength=edge_id.size)
    edge_source, edge_target = np.divmod(edge_id, n_states)  # sorted by source; re-sort by target
    by_target = np.argsort(edge_target, kind="stable")
    edge_source, edge_target, edge_weight = edge_source[by_target], edge_target[by_target], edge_weight[by_target]
    in_degree = np.bincount(edge_target, minlength=n_states)
    width = max(1, int(in_degree.max(initial=0)))
    slot = np.arange(edge_target.size) - np.repeat(np.cumsum(in_degree) - in_degree, in_degree)
    predecessor = np.zeros((n_states, width), dtype=np.int64)
    log_predecessor_weight = np.full((n_states, width), -np.inf)
    predecessor[edge_target, slot] = edge_source
    log_predecessor_weight[edge_target, slot] = np.log(edge_weight)
    return _Tables(
        next_state=next_state,
        log_prob=log_prob,
        rewards=np.asarray(mdp.rewards, dtype=np.float64),
        terminal=terminal,
        log_start=log_start,
        predecessor=predecessor,
        log_predecessor_weight=log_predecessor_weight,
    )


def _log_rewards(tables: _Tables, forbidden: np.ndarray) -> np.ndarray:
    return np.where(forbidden, -np.inf, tables.rewards)


def _log_partition(tables: _Tables, forbidden: np.ndarray, horizon: int) -> np.ndarray:
    log_reward = _log_rewards(tables, forbidden)
    log_z = np.empty((horizon + 1, log_reward.size))
    log_z[horizon] = log_reward
    for t in range(horizon - 1, -1, -1):
        to_go = _logsumexp(tables.log_prob + log_z[t + 1][tables.next_state], axis=(1, 2))
        log_z[t] = np.where(tables.terminal, log_reward, log_reward + to_go)
    return log_z


def _log_total(tables: _Tables, log_z: np.ndarray) -> float:
    return float(_logsumexp(tables.log_start + log_z[0], axis=0))


def _first_visit_probabilities(tables: _Tables, forbidden: np.ndarray, log_z: np.ndarray, candidates: np.ndarray):
    """Forward pass: ``P(visit c) = sum_t alpha^c_t(c) Z_t(c) / Z`` for every candidate ``c``.

    ``alpha^c_t(s)`` is the weight of the prefixes ``s_0 .. s_t = s`` that have not visited
    ``c`` before time ``t`` (rewards of ``s_0 .. s_{t-1}`` and transition probabilities
    included), so ``alpha^c_t(c) Z_t(c)`` is the mass of the trajectories first visiting ``c``
    at time ``t``; these events are disjoint, so their sum is the visit probability.
    """
    horizon = log_z.shape[0] - 1
    rows = np.arange(candidates.size)
    # A trajectory leaves s with weight exp(r(s)) unless s is terminal (it stops there).
    log_leave = np.where(tables.terminal, -np.inf, _log_rewards(tables, forbidden))
    log_alpha = np.tile(tables.log_start, (candidates.size, 1))
    log_mass = np.full(candidates.size, -np.inf)
    for t in range(horizon + 1):
        log_mass = np.logaddexp(log_mass, log_alpha[rows, candidates] + log_z[t, candidates])
        if t == horizon:
            break
        log_alpha[rows, candidates] = -np.inf  # only first visits count
        outgoing = log_alpha + log_leave
        log_alpha = _logsumexp(outgoing[:, tables.predecessor] + tables.log_predecessor_weight, axis=-1)
    return np.exp(log_mass - _log_total(tables, log_z))


def _trajectory_log_likelihoods(tables: _Tables, trajectories, forbidden: np.ndarray, log_z: np.ndarray):
    """Log-probability of each trajectory's observed state-action pairs.

    The successor of the last pair is not observed (a terminal state contributes no pair).
    If the last pair can move into a terminal state, the trajectory is taken to have ended
    there (summing over its terminal successors); otherwise it is taken to have been cut and
    its continuation is summed over, with the to-go ``Z_n`` of the remaining horizon.
    """
    horizon = log_z.shape[0] - 1
    log_reward = _log_rewards(tables, forbidden)
    log_total = _log_total(tables, log_z)
    out = np.empty(len(trajectories))
    for index, (states, actions) in enumerate(trajectories):
        n_pairs = states.size
        if n_pairs > horizon:
            out[index] = -np.inf
            continue
        steps = _step_log_probabilities(tables, states, actions)
        successors = tables.next_state[states[-1], actions[-1]]
        last = tables.log_prob[states[-1], actions[-1]] + log_z[n_pairs][successors]
        ends = tables.terminal[successors] & np.isfinite(tables.log_prob[states[-1], actions[-1]])
        if ends.any():
            last = np.where(ends, last, -np.inf)
        out[index] = (
            tables.log_start[states[0]] - log_total + np.sum(log_reward[states]) + np.sum(steps) + _logsumexp(last, 0)
        )
    return out


def _step_log_probabilities(tables: _Tables, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """``log P(s_{t+1} | s_t, a_t)`` for the observed transitions inside a trajectory, shape (n - 1,)."""
    hits = tables.next_state[states[:-1], actions[:-1]] == states[1:, None]
    with np.errstate(divide="ignore"):
        return np.log(np.sum(np.where(hits, np.exp(tables.log_prob[states[:-1], actions[:-1]]), 0.0), axis=-1))


def _split_trajectories(demonstrations: Demonstrations):
    """``[(states, actions), ...]`` per trajectory id, in order of first appearance."""
    states = np.asarray(demonstrations.state, dtype=np.int64)
    actions = np.asarray(demonstrations.action, dtype=np.int64)
    trajectory = np.asarray(demonstrations.trajectory, dtype=np.int64)
    ids, first = np.unique(trajectory, return_index=True)
    return [(states[trajectory == i], actions[trajectory == i]) for i in ids[np.argsort(first)]]


def _validate_start_states(start_states, n_states: int) -> np.ndarray:
    try:
        array = np.atleast_1d(np.asarray(start_states, dtype=np.float64))
    except (TypeError, ValueError) as error:
        raise ValueError(f"start_states must be integer state ids, got {start_states!r:.80}") from error
    if array.ndim != 1 or array.size == 0:
        raise ValueError(f"start_states must be a non-empty list of state ids, got shape {array.shape}")
    if not np.all(np.isfinite(array)) or np.any(array != np.round(array)):
        raise ValueError(f"start_states must hold integer state ids, got {array.tolist()}")
    if np.any((array < 0) | (array >= n_states)):
        raise ValueError(f"start_states must lie in [0, {n_states}), got {array.tolist()}")
    return array.astype(np.int64)


def _check_trajectories(tables: _Tables, trajectories, start_states: np.ndarray) -> None:
    """ValueError, naming the trajectory, for demonstrations the max-ent model cannot produce."""
    for index, (states, actions) in enumerate(trajectories):
        if tables.terminal[states].any():
            raise ValueError(
                f"demonstrations: trajectory {index} has a pair in terminal state {states[tables.terminal[states]][0]} "
                "(a trajectory stops on reaching a terminal state)"
            )
        if states[0] not in start_states:
            raise ValueError(f"demonstrations: trajectory {index} starts in state {states[0]}, not in start_states")
        impossible = ~np.isfinite(_step_log_probabilities(tables, states, actions))
        if impossible.any():
            t = int(np.argmax(impossible))
            raise ValueError(
                f"demonstrations: trajectory {index} moves from state {states[t]} with action {actions[t]} "
                f"to state {states[t + 1]}, which has probability 0"
            )


def maxent_log_partition(mdp: TabularMDP, forbidden, horizon: int) -> np.ndarray:
    """The backward pass: ``log Z_t(s)`` of the max-ent model with ``forbidden`` states.

    Parameters
    ----------
    mdp : TabularMDP
    forbidden : array_like, shape (S,), bool
        Constraint states (reward ``-inf``).
    horizon : int
        ``T``, the most transitions a trajectory makes.

    Returns
    -------
    log_z : ndarray, shape (T + 1, S)
        ``log_z[t, s]``: log of the total weight of the continuations from ``s`` at time ``t``,
        ``r(s)`` included; ``-inf`` where every continuation is forbidden.
    """
    tables = _tables(mdp, np.zeros(1, dtype=np.int64))
    return _log_partition(tables, np.asarray(forbidden, dtype=bool), int(horizon))


def maxent_first_visit_probabilities(mdp: TabularMDP, start_states, forbidden, horizon: int, candidates):
    """The forward pass: probability that a max-ent trajectory visits each candidate state.

    Parameters
    ----------
    mdp : TabularMDP
    start_states : array_like, shape (n_start,), int
        The start distribution is uniform over these (with multiplicity).
    forbidden : array_like, shape (S,), bool
    horizon : int
    candidates : array_like, shape (C,), int

    Returns
    -------
    ndarray, shape (C,)
        ``P(trajectory visits c)``, which equals ``1 - Z(forbidden + c) / Z(forbidden)``.
    """
    tables = _tables(mdp, _validate_start_states(start_states, mdp.n_states))
    forbidden = np.asarray(forbidden, dtype=bool)
    log_z = _log_partition(tables, forbidden, int(horizon))
    return _first_visit_probabilities(tables, forbidden, log_z, np.asarray(candidates, dtype=np.int64))


def maxent_trajectory_log_likelihoods(mdp: TabularMDP, demonstrations, start_states, forbidden, horizon: int):
    """Log-probability of each demonstrated trajectory under the max-ent model.

    Parameters
    ----------
    mdp : TabularMDP
    demonstrations : Demonstrations
        Pairs grouped into trajectories by ``trajectory`` id (ids in order of first appearance).
    start_states : array_like, shape (n_start,), int
    forbidden : array_like, shape (S,), bool
    horizon : int

    Returns
    -------
    ndarray, shape (n_trajectories,)
        ``-inf`` for a trajectory the model cannot produce (longer than ``horizon``, outside the
        start states, through a forbidden state, or with an impossible transition).
    """
    tables = _tables(mdp, _validate_start_states(start_states, mdp.n_states))
    forbidden = np.asarray(forbidden, dtype=bool)
    trajectories = _split_trajectories(validate_demonstrations(demonstrations, mdp))
    log_z = _log_partition(tables, forbidden, int(horizon))
    return _trajectory_log_likelihoods(tables, trajectories, forbidden, log_z)
