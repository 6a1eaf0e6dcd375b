"""How much an expert's answers at a state would tell about the constraints: the mutual information.

A query asks the expert for ``M`` actions at a state ``s``; given the parameters
``theta = (C, r_p)`` they are independent draws from the Boltzmann policy
``pi(. | s, theta) = softmax(beta Q_theta(s, .))``. The information the answers carry
about ``theta`` under the current posterior is (Houlsby et al. 2011's BALD for ``M = 1``)

    I(a_1..a_M; theta | D) = H[ E_theta p(a_1..a_M | theta) ] - M E_theta H[ pi(. | s, theta) ],

the second term because the answers are independent given ``theta``. The answers
matter only through their counts ``n`` (a vector of ``A`` counts summing to ``M``), so the
first term is, exactly,

    H = - sum_n  multinomial(M; n) pbar(n) log pbar(n),    pbar(n) = E_theta prod_a pi_a^{n_a},

a sum over the ``binomial(M + A - 1, A - 1)`` count vectors (286 for 10 answers among 4
actions), with ``E_theta`` the mean over thinned posterior draws. The score is exact
for the empirical posterior of the draws; its Monte Carlo error is that of a mean over them.

This is why the largest posterior variance is a poor place to ask (issue 15): an answer at
``s`` depends on the rewards of ``s``'s successors, not on ``s``'s own, so the state whose
bit is least certain is often one whose answers say nothing about it. The information
score weighs every draw's whole policy at ``s``.
"""

from __future__ import annotations

import functools
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

from bicrl.model.blocks import map_in_blocks
from bicrl.model.draw_policies import log_policies_of_draws
from bicrl.model.mdp import TabularMDP

__all__ = ["answer_counts", "information_scores", "policy_information"]

MAX_COUNT_VECTORS = 20_000
"""Refuse queries whose count vectors would exceed this (e.g. 50 answers among 5 actions)."""


def answer_counts(n_answers: int, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
    """Every way ``n_answers`` answers fall among ``n_actions`` actions, with its number of orders.

    Returns
    -------
    counts : ndarray of int, shape (K, A)
        Each row sums to ``n_answers``; ``K = binomial(n_answers + A - 1, A - 1)``.
    log_multinomial : ndarray of float64, shape (K,)
        ``log(n_answers! / prod_a counts[k, a]!)``.

    Raises
    ------
    ValueError
        If ``n_answers < 1``, ``n_actions < 1`` or ``K`` exceeds :data:`MAX_COUNT_VECTORS`.
    """
    if isinstance(n_answers, bool) or not isinstance(n_answers, (int, np.integer)) or n_answers < 1:
        raise ValueError(f"n_answers must be an integer >= 1, got {n_answers!r}")
    if isinstance(n_actions, bool) or not isinstance(n_actions, (int, np.integer)) or n_actions < 1:
        raise ValueError(f"n_actions must be an integer >= 1, got {n_actions!r}")
    n_vectors = math.comb(n_answers + n_actions - 1, n_actions - 1)
    if n_vectors > MAX_COUNT_VECTORS:
        raise ValueError(
            f"{n_answers} answers among {n_actions} actions make {n_vectors} count vectors "
            f"(at most {MAX_COUNT_VECTORS}): ask for fewer answers per query"
        )
    # Stars and bars: the positions of the A - 1 bars among M + A - 1 slots.
    rows = []
    for bars in itertools.combinations(range(n_answers + n_actions - 1), n_actions - 1):
        edges = (-1, *bars, n_answers + n_actions - 1)
        rows.append([edges[i + 1] - edges[i] - 1 for i in range(n_actions)])
    counts = np.asarray(rows, dtype=np.int64).reshape(n_vectors, n_actions)
    log_multinomial = math.lgamma(n_answers + 1) - np.sum([[math.lgamma(c + 1) for c in row] for row in counts], axis=1)
    return counts, np.asarray(log_multinomial, dtype=np.float64)


def policy_information(log_policies, n_answers: int = 1):
    """Mutual information between ``n_answers`` answers at each state and the parameters.

    Parameters
    ----------
    log_policies : Array, shape (D, S, A)
        ``log pi(a | s, theta_d)`` of ``D`` posterior draws (equally weighted).
    n_answers : int
        Answers per query (``M_D``).

    Returns
    -------
    Array, shape (S,)
        In nats, >= 0 up to rounding; 0 where every draw has the same policy.
    """
    log_policies = jnp.asarray(log_policies)
    n_draws, _, n_actions = log_policies.shape
    counts, log_multinomial = answer_counts(n_answers, n_actions)
    dtype = log_policies.dtype
    counts = jnp.asarray(counts, dtype)
    log_multinomial = jnp.asarray(log_multinomial, dtype)
    # A policy entry may be -inf (beta Q far below the best action): 0 * -inf must count as 0.
    finite = jnp.maximum(log_policies, jnp.finfo(dtype).min / (2 * n_answers))
    # log prod_a pi_a^{n_a} of every draw, state and count vector: (D, S, K).
    log_sequence = jnp.einsum("dsa,ka->dsk", finite, counts)
    log_mean = logsumexp(log_sequence, axis=0) - jnp.log(n_draws)  # (S, K)
    marginal_entropy = -jnp.sum(jnp.exp(log_multinomial + log_mean) * log_mean, axis=-1)
    policy_entropy = -jnp.sum(jnp.exp(log_policies) * finite, axis=-1)  # (D, S)
    return jnp.maximum(marginal_entropy - n_answers * jnp.mean(policy_entropy, axis=0), 0.0)


def information_scores(mdp: TabularMDP, constraints, penalty, beta: float, n_answers: int = 1) -> np.ndarray:
    """:func:`policy_information` of the posterior draws ``(constraints, penalty)``: one score per state.

    Parameters
    ----------
    mdp : TabularMDP
    constraints : array_like, shape (D, S), 0/1
        Posterior draws (thin them: a few hundred are plenty).
    penalty : array_like, shape (D,)
    beta : float
        The demonstrator's rationality.
    n_answers : int
        Answers per query.

    Returns
    -------
    ndarray of float, shape (S,)
        Nats of information about ``(C, r_p)`` in ``n_answers`` answers at each state.

    Raises
    ------
    ValueError
        If ``n_answers`` is not a positive integer (or makes too many count vectors), or no
        draw's value iteration converged.
    """
    log_policies, converged = log_policies_of_draws(mdp, constraints, penalty, beta)
    if not np.any(converged):
        raise ValueError("value iteration converged at none of the draws: no information can be scored")
    log_policies = log_policies[converged]  # a draw without a solution says nothing about the answers
    n_draws, n_states, n_actions = log_policies.shape
    n_vectors = answer_counts(n_answers, n_actions)[0].shape[0]
    # Blocks of states (a power of two, so that few block sizes compile) keep the
    # (D, block, K) array near _BLOCK_ELEMENTS on large grids and long runs.
    block = 1 << max(0, int(np.log2(max(1, _BLOCK_ELEMENTS // (n_draws * n_vectors)))))
    states_first = np.ascontiguousarray(np.swapaxes(log_policies, 0, 1))  # (S, D, A)
    return np.asarray(map_in_blocks(_state_block_information(n_answers), states_first, block=min(block, n_states)))


_BLOCK_ELEMENTS = 1 << 24


@functools.cache
def _state_block_information(n_answers: int):
    @jax.jit
    def score(block):  # (block, D, A)
        return policy_information(jnp.swapaxes(block, 0, 1), n_answers)

    return score
