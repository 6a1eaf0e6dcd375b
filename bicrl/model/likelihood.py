"""The Boltzmann (softmax-rational) likelihood of demonstrations."""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.scipy.special import logsumexp

__all__ = [
    "PairCounts",
    "boltzmann_log_likelihood",
    "boltzmann_log_policy",
    "boltzmann_policy",
    "boltzmann_task_log_likelihoods",
    "demonstrator_counts",
    "n_demonstrators_of",
    "pair_counts",
    "state_action_counts",
    "validate_beta",
]


def validate_beta(beta, name: str = "beta") -> float:
    """``beta`` as a float, checked on the host: one finite number >= 0, finite in JAX's float dtype.

    A ``beta`` beyond float32's largest number (3.4e38) would become inf inside the
    likelihood, and ``inf * 0`` is NaN.

    Raises
    ------
    ValueError
        Naming ``name``.
    """
    if isinstance(beta, int) and not isinstance(beta, bool):
        value = float(beta) if abs(beta) < 2**1000 else math.inf
    else:
        try:
            array = np.asarray(beta)
        except ValueError:  # ragged nested lists
            array = np.asarray(None)
        if array.shape != () or array.dtype.kind not in "iuf":
            raise ValueError(f"{name} must be a number >= 0, got {beta!r:.80}")
        value = float(array)
    float_dtype = jnp.zeros(()).dtype
    if not (math.isfinite(value) and 0.0 <= value <= float(np.finfo(float_dtype).max)):
        raise ValueError(f"{name} must be finite and >= 0 (in {np.dtype(float_dtype).name}), got {beta!r:.80}")
    return value


def boltzmann_policy(q_values, beta):
    """Action probabilities ``pi(a | s) = exp(beta Q(s, a)) / sum_b exp(beta Q(s, b))``.

    Parameters
    ----------
    q_values : Array, shape (S, A)
    beta : float
        Rationality (inverse temperature), >= 0.

    Returns
    -------
    Array, shape (S, A)
    """
    logits = _shifted_logits(q_values, beta)
    return jnp.exp(logits - logsumexp(logits, axis=-1, keepdims=True))


class PairCounts(NamedTuple):
    """Demonstrations reduced to how often each (state, action) pair occurs: all the likelihood uses.

    A sampler that takes these instead of the pairs compiles one program for every data
    set on the same MDP (the pairs' length ``N`` is part of a compiled program's shape, so
    each new demonstration file compiled afresh, tens of seconds).

    Attributes
    ----------
    counts : Array, shape (S, A) or (D, S, A), float
        Exact integers (below 2**24 in float32); with a leading demonstrator dim, each of
        ``D`` demonstrators' counts apart (for one rationality per demonstrator).
    """

    counts: jnp.ndarray


def pair_counts(
    demonstrations, n_states: int, n_actions: int, dtype=jnp.float32, by_demonstrator: bool = False
) -> PairCounts:
    """:class:`PairCounts` of ``demonstrations``, counted on the host (no compilation per ``N``).

    Parameters
    ----------
    demonstrations : Demonstrations
        ``state`` and ``action`` of shape (N,), valid ids.
    n_states, n_actions : int
    dtype : dtype of the counts
    by_demonstrator : bool
        Count each demonstrator's pairs apart, shape (D, S, A) (the demonstrations must
        have a ``demonstrator`` column). Default False: all pairs together, shape (S, A).

    Returns
    -------
    PairCounts

    Raises
    ------
    ValueError
        With ``by_demonstrator`` for demonstrations without demonstrators.
    """
    if not by_demonstrator:
        counts = np.zeros((n_states, n_actions), np.float64)
        np.add.at(counts, (np.asarray(demonstrations.state), np.asarray(demonstrations.action)), 1.0)
        return PairCounts(jnp.asarray(counts, dtype))
    if getattr(demonstrations, "demonstrator_names", None) is None:
        raise ValueError("by_demonstrator needs demonstrations with a demonstrator column")
    counts = np.zeros((len(demonstrations.demonstrator_names), n_states, n_actions), np.float64)
    indices = (np.asarray(demonstrations.demonstrator), np.asarray(demonstrations.state))
    np.add.at(counts, (*indices, np.asarray(demonstrations.action)), 1.0)
    return PairCounts(jnp.asarray(counts, dtype))


def state_action_counts(demonstrations, n_states: int, n_actions: int, dtype=jnp.float32):
    """How often each (state, action) pair occurs in ``demonstrations``.

    Parameters
    ----------
    demonstrations : Demonstrations or PairCounts
        ``state`` and ``action`` of shape (N,), or the counts themselves.
    n_states, n_actions : int
    dtype : dtype of the counts

    Returns
    -------
    Array, shape (n_states, n_actions), or as the :class:`PairCounts` given
    """
    if isinstance(demonstrations, PairCounts):
        return demonstrations.counts.astype(dtype)
    counts = jnp.zeros((n_states, n_actions), dtype)
    return counts.at[demonstrations.state, demonstrations.action].add(1)


def demonstrator_counts(demonstrations, n_states: int, n_actions: int, dtype=jnp.float32):
    """Each demonstrator's pair counts, shape (D, S, A), from (D, S, A) :class:`PairCounts` or the pairs.

    Raises
    ------
    ValueError
        For demonstrations without demonstrators (checked at trace time).
    """
    if isinstance(demonstrations, PairCounts):
        if demonstrations.counts.ndim != 3:
            raise ValueError(f"per-demonstrator counts must have shape (D, S, A), got {demonstrations.counts.shape}")
        return demonstrations.counts.astype(dtype)
    names = getattr(demonstrations, "demonstrator_names", None)
    if names is None:
        raise ValueError("one beta per demonstrator needs demonstrations with a demonstrator column")
    counts = jnp.zeros((len(names), n_states, n_actions), dtype)
    return counts.at[demonstrations.demonstrator, demonstrations.state, demonstrations.action].add(1)


def n_demonstrators_of(demonstrations) -> int | None:
    """``D`` of per-demonstrator data (:class:`PairCounts` of shape (D, S, A) or pairs with a
    demonstrator column), else None: all pairs from one demonstrator."""
    if isinstance(demonstrations, PairCounts):
        return demonstrations.counts.shape[0] if demonstrations.counts.ndim == 3 else None
    names = getattr(demonstrations, "demonstrator_names", None)
    return None if names is None else len(names)


def boltzmann_log_likelihood(q_values, demonstrations, beta):
    """``sum_i [beta Q(s_i, a_i) - logsumexp_a beta Q(s_i, a)]`` (paper, Eq. 4).

    Computed as ``sum_{s,a} N(s, a) log pi(a | s)`` with the pair counts ``N`` of
    :func:`state_action_counts`: the log-softmax is taken once per state instead of once
    per pair (28 us -> 1 us per evaluation with 1389 pairs on the paper's grid), and with
    ``logsumexp`` so that it stays finite for any finite ``beta * Q``.

    Parameters
    ----------
    q_values : Array, shape (S, A)
    demonstrations : Demonstrations or PairCounts
        ``state`` and ``action`` of shape (N,), or their counts.
    beta : float or Array, shape (D,)
        Rationality: one for every pair, or one per demonstrator (then ``demonstrations``
        are per demonstrator, :func:`demonstrator_counts`, and the log-likelihood is the
        sum over demonstrators of each one's at its own ``beta``).

    Returns
    -------
    Array, shape ()
    """
    if jnp.ndim(beta) == 1:
        # One solve serves every demonstrator: Q does not depend on beta.
        log_policies = jax.vmap(lambda one_beta: boltzmann_log_policy(q_values, one_beta))(beta)
        counts = demonstrator_counts(demonstrations, *q_values.shape, dtype=log_policies.dtype)
        if counts.shape[0] != log_policies.shape[0]:
            raise ValueError(f"beta has {log_policies.shape[0]} entries but there are {counts.shape[0]} demonstrators")
        return jnp.sum(jnp.where(counts > 0, counts * log_policies, 0.0))
    log_policy = boltzmann_log_policy(q_values, beta)
    counts = state_action_counts(demonstrations, *q_values.shape, dtype=log_policy.dtype)
    # Pairs never demonstrated contribute nothing, even where log_policy is -inf.
    return jnp.sum(jnp.where(counts > 0, counts * log_policy, 0.0))


def boltzmann_task_log_likelihoods(q_values, demonstrations, beta, task_membership):
    """Each task's share of :func:`boltzmann_log_likelihood`: the sum over the pairs at its states.

    For the disjoint union of several tasks (:mod:`~bicrl.model.tasks`), whose per-task
    penalties the Gibbs kernel draws from each task's own conditional.

    Parameters
    ----------
    q_values : Array, shape (S, A)
    demonstrations : Demonstrations or PairCounts
        All tasks' pairs, in the union's state ids (one demonstrator).
    beta : float
    task_membership : Array, shape (S, T), 0/1
        ``task_membership[s, t] = 1`` when state ``s`` belongs to task ``t`` (one task per state).

    Returns
    -------
    Array, shape (T,)
        Summing to :func:`boltzmann_log_likelihood` (up to rounding).
    """
    log_policy = boltzmann_log_policy(q_values, beta)
    counts = state_action_counts(demonstrations, *q_values.shape, dtype=log_policy.dtype)
    per_state = jnp.sum(jnp.where(counts > 0, counts * log_policy, 0.0), axis=-1)
    # A segment sum, not membership.T @ per_state: 0 * -inf would make another task's sum NaN.
    task_of_state = jnp.argmax(task_membership, axis=-1)
    return jax.ops.segment_sum(per_state, task_of_state, num_segments=task_membership.shape[-1])


def boltzmann_log_policy(q_values, beta):
    """``log pi(a | s) = beta Q(s, a) - logsumexp_a' beta Q(s, a')``, shape (S, A) (finite for finite ``beta * Q``).

    The pointwise log-likelihood of a pair ``(s_i, a_i)`` is ``log_policy[s_i, a_i]``.
    """
    logits = _shifted_logits(q_values, beta)
    return logits - logsumexp(logits, axis=-1, keepdims=True)


def _shifted_logits(q_values, beta):
    """``beta * (Q - max_a Q)``, shape of ``q_values``: <= 0, and exactly 0 at the best actions.

    The softmax is unchanged by the shift, but its float32 value is not: compiled by XLA
    on CPU, ``logsumexp(beta * Q)`` fuses ``beta * Q - max`` into ``fma(beta, Q, -max)``,
    which keeps the unrounded product, so the best action's shifted logit is the product's
    rounding error instead of 0 (with ``|beta * Q| = 1e10`` about 500, and ``exp`` of it
    inf: the log-likelihood came out NaN under jit and finite outside it). Shifting ``Q``
    first keeps the best logit at exactly 0 for any finite ``beta``. The maximum carries
    no gradient: the log-softmax does not depend on it.
    """
    return beta * (q_values - lax.stop_gradient(jnp.max(q_values, axis=-1, keepdims=True)))
