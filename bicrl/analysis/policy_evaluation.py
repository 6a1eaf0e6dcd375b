"""Exact evaluation of a deterministic stationary policy under posterior draws: returns and violation probabilities.

**Violation probability.** Under one constraint vector ``C``, the policy's Markov chain
``P_pi`` enters a state with ``C = 1`` before it terminates with probability ``h_C(s0)``,
the smallest non-negative solution of ``h = C + (1 - C)(1 - terminal) P_pi h`` (constraint
states made absorbing). ``h = 0`` on the states from which no constraint state can be
reached, and on the others it solves a nonsingular sparse linear system (every such
state leaves that set with positive probability). A start state in ``C`` is a violation
at step 0. With a ``horizon`` H, ``h`` is the probability of entering one within steps
0..H (H steps of the same recursion). Under the posterior,
``P(violation | D) = E[h_C(s0) | D]``, the mean over the (evenly thinned) draws; ``h``
depends on ``C`` alone, so each distinct ``C`` among the draws is solved once. Its Monte
Carlo standard error comes from ArviZ's ESS of ``h_C(s0)`` over the chains' draws.

Returns are discounted (the MDP's gamma); violations are counted over the whole episode,
undiscounted, until termination (or the horizon). The policies themselves are made in
:mod:`bicrl.analysis.planning`.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np

from bicrl.analysis.posterior_draws import PosteriorDraws, check_draws, expected_rewards
from bicrl.model.mdp import TabularMDP

__all__ = [
    "MAX_DENSE_STATES",
    "PolicyMetrics",
    "evaluate_policy",
    "policy_transition_matrix",
    "policy_values",
    "violation_probabilities",
]


class PolicyMetrics(NamedTuple):
    """A policy's returns and violation probabilities from each start state.

    Attributes
    ----------
    start_states : ndarray, shape (n,), int
    expected_return : ndarray, shape (n,)
        ``E[V^pi_theta(s0) | D]``, discounted, under the posterior.
    violation_probability : ndarray, shape (n,)
        ``P(the episode enters a constraint state | D)``.
    violation_mcse : ndarray, shape (n,)
        Its Monte Carlo standard error (ArviZ; 0 where every draw agrees).
    nominal_return : ndarray, shape (n,)
        The return under the nominal rewards (no state constrained).
    true_return : ndarray, shape (n,), or None
        Under the true constraints and penalty, where both are known.
    true_violation_probability : ndarray, shape (n,), or None
        Under the true constraints, where known.
    """

    start_states: np.ndarray
    expected_return: np.ndarray
    violation_probability: np.ndarray
    violation_mcse: np.ndarray
    nominal_return: np.ndarray
    true_return: np.ndarray | None
    true_violation_probability: np.ndarray | None


def _check_actions(mdp: TabularMDP, actions) -> np.ndarray:
    actions = np.asarray(actions)
    if actions.shape != (mdp.n_states,) or not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(f"actions must be {mdp.n_states} integer action ids, got {actions.dtype} {actions.shape}")
    if np.any((actions < 0) | (actions >= mdp.n_actions)):
        raise ValueError(
            f"actions must lie in [0, {mdp.n_actions}), got {actions[(actions < 0) | (actions >= mdp.n_actions)][0]}"
        )
    return actions.astype(np.int64)


def policy_transition_matrix(mdp: TabularMDP, actions):
    """``P_pi[s, s'] = P(s' | s, pi(s))`` as a sparse CSR array (S, S); rows of terminal states are 0.

    Raises
    ------
    ValueError
        If ``actions`` is not one valid action id per state.
    """
    from scipy import sparse

    actions = _check_actions(mdp, actions)
    next_state = np.asarray(mdp.next_state)
    prob = np.asarray(mdp.prob, dtype=np.float64)
    n_states, _, n_successors = next_state.shape
    states = np.arange(n_states)
    live = ~np.asarray(mdp.terminal, dtype=bool)
    data = np.where(live[:, None], prob[states, actions], 0.0).ravel()
    rows = np.repeat(states, n_successors)
    columns = next_state[states, actions].ravel()
    matrix = sparse.csr_array((data, (rows, columns)), shape=(n_states, n_states))  # repeated entries are summed
    matrix.eliminate_zeros()
    return matrix


def policy_values(mdp: TabularMDP, actions, rewards) -> np.ndarray:
    """Exact policy evaluation: ``V = R + gamma (1 - terminal) P_pi V``, float64.

    Parameters
    ----------
    mdp : TabularMDP
    actions : array_like, shape (S,), int
    rewards : array_like, shape (S,) or (S, D)
        One reward vector, or one per column (a single LU factorisation serves them all).

    Returns
    -------
    ndarray, shape of ``rewards``
    """
    from scipy import sparse
    from scipy.sparse.linalg import splu

    rewards = np.asarray(rewards, dtype=np.float64)
    if rewards.shape[:1] != (mdp.n_states,) or rewards.ndim > 2:
        raise ValueError(f"rewards must have shape ({mdp.n_states},) or ({mdp.n_states}, D), got {rewards.shape}")
    transitions = policy_transition_matrix(mdp, actions)
    system = sparse.identity(mdp.n_states, format="csc") - float(mdp.gamma) * transitions.tocsc()
    return splu(sparse.csc_matrix(system)).solve(rewards)


def violation_probabilities(mdp: TabularMDP, actions, constraints, horizon: int | None = None) -> np.ndarray:
    """The probability that the policy's episode enters a constraint state, from every state.

    Parameters
    ----------
    mdp : TabularMDP
    actions : array_like, shape (S,), int
    constraints : array_like, shape (S,) or (D, S), bool
        One constraint vector, or one per draw.
    horizon : int, optional
        Count entries within steps 0..horizon only; default: until termination.

    Returns
    -------
    ndarray, shape (D, S) (or (S,) for one vector), float64 in [0, 1]
        ``h[d, s]``: starting in ``s``, the probability of entering ``{s' : constraints[d, s']}``
        (at step 0 if ``s`` is one).

    Raises
    ------
    ValueError
        On shapes that do not fit ``mdp``, or a negative horizon.
    """
    constraints = np.asarray(constraints)
    single = constraints.ndim == 1
    constraints = np.atleast_2d(constraints).astype(bool)
    if constraints.ndim != 2 or constraints.shape[1] != mdp.n_states:
        raise ValueError(
            f"constraints must have shape ({mdp.n_states},) or (D, {mdp.n_states}), got {constraints.shape}"
        )
    if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 0):
        raise ValueError(f"horizon must be a non-negative integer or None, got {horizon!r}")
    transitions = policy_transition_matrix(mdp, actions)
    distinct, inverse = np.unique(constraints, axis=0, return_inverse=True)
    if horizon is None:
        hitting = _hitting_probabilities(transitions, distinct)
    else:
        hitting = _hitting_within(transitions, distinct, int(horizon))
    result = np.clip(hitting[inverse.reshape(-1)], 0.0, 1.0)
    return result[0] if single else result


def _hitting_within(transitions, constraints: np.ndarray, horizon: int) -> np.ndarray:
    """``h_{t+1} = C + (1 - C) P h_t`` from ``h_0 = C``, ``horizon`` times, for every row of ``constraints``."""
    inside = constraints.T.astype(np.float64)  # (S, U)
    hitting = inside.copy()
    for _ in range(horizon):
        hitting = inside + (1.0 - inside) * (transitions @ hitting)
    return hitting.T


# Dense solves of the hitting probabilities up to this many states (a batch of (S, S) systems);
# beyond, one sparse solve per distinct constraint vector.
MAX_DENSE_STATES = 400
_DENSE_BATCH_BYTES = 32 * 2**20


def _hitting_probabilities(transitions, constraints: np.ndarray) -> np.ndarray:
    """The smallest non-negative ``h = C + (1 - C) P h`` (enter C before termination), every row of ``constraints``.

    ``h`` is 1 on C, 0 where C cannot be reached, and on the transient states ``T`` (those
    that can reach C) ``h_T = P_TT h_T + P_TC 1``: written over all states as
    ``(I - diag(T) P) h = C``, nonsingular because every state of ``T`` leaves ``T`` with
    positive probability.
    """
    n_states = transitions.shape[0]
    inside = constraints.T  # (S, U)
    # The states from which C can be reached: grown backwards along the policy's edges.
    edges = (transitions > 0).astype(np.float64)
    reaches = inside.copy()
    while True:
        grown = reaches | ((edges @ reaches.astype(np.float64)) > 0)
        if np.array_equal(grown, reaches):
            break
        reaches = grown
    transient = (reaches & ~inside).T  # (U, S)
    hitting = constraints.astype(np.float64)
    if n_states <= MAX_DENSE_STATES:
        dense = transitions.toarray()
        batch = max(1, _DENSE_BATCH_BYTES // (8 * n_states * n_states))
        for start in range(0, constraints.shape[0], batch):
            rows = transient[start : start + batch, :, None]
            systems = np.eye(n_states) - np.where(rows, dense[None], 0.0)
            hitting[start : start + batch] = np.linalg.solve(systems, hitting[start : start + batch, :, None])[..., 0]
        return hitting
    from scipy import sparse
    from scipy.sparse.linalg import spsolve

    for index, constrained in enumerate(constraints):
        states = np.flatnonzero(transient[index])
        if states.size == 0:
            continue
        rows = transitions[states]
        system = sparse.identity(states.size, format="csc") - sparse.csc_matrix(rows[:, states])
        hitting[index, states] = np.atleast_1d(spsolve(system, rows @ constrained.astype(np.float64)))
    return hitting


def _mcse(values: np.ndarray, n_chains: int) -> np.ndarray:
    """ArviZ's MCSE of the mean of each column of ``values`` (D, n), draws chain-major; 0 for a constant column."""
    import arviz_stats as az
    import xarray as xr

    by_chain = values.reshape(n_chains, values.shape[0] // n_chains, values.shape[1])
    if by_chain.shape[1] < 4:  # ArviZ needs a few draws a chain
        return np.full(values.shape[1], np.nan)
    dataset = xr.Dataset({"x": (("chain", "draw", "start"), by_chain)})
    with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        mcse = np.asarray(az.mcse(dataset)["x"], dtype=np.float64)
    constant = np.all(values == values[:1], axis=0)
    return np.where(constant, 0.0, mcse)


def evaluate_policy(environment, draws: PosteriorDraws, actions, horizon: int | None = None) -> PolicyMetrics:
    """A policy's posterior expected return and violation probability from each start (and under the truth).

    Parameters
    ----------
    environment : Environment
        Its MDP, start states, and true constraints and penalty where known.
    draws : PosteriorDraws
    actions : array_like, shape (S,), int
    horizon : int, optional
        See :func:`violation_probabilities`.

    Returns
    -------
    PolicyMetrics
    """
    mdp = environment.mdp
    check_draws(draws, mdp.n_states)
    starts = np.asarray(environment.start_states, dtype=np.int64)
    nominal = np.asarray(mdp.rewards, dtype=np.float64)
    columns = [expected_rewards(nominal, draws), nominal]
    truth = environment.true_constraints
    if truth is not None and environment.true_penalty is not None:
        columns.append(np.where(np.asarray(truth, bool), float(environment.true_penalty), nominal))
    values = policy_values(mdp, actions, np.stack(columns, axis=1))[starts]
    hitting = violation_probabilities(mdp, actions, draws.constraints, horizon)[:, starts]
    true_violation = None
    if truth is not None:
        true_violation = violation_probabilities(mdp, actions, np.asarray(truth, bool), horizon)[starts]
    return PolicyMetrics(
        start_states=starts,
        expected_return=values[:, 0],
        violation_probability=hitting.mean(axis=0),
        violation_mcse=_mcse(hitting, draws.n_chains),
        nominal_return=values[:, 1],
        true_return=values[:, 2] if len(columns) == 3 else None,
        true_violation_probability=true_violation,
    )
