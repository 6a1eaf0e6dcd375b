"""The Boltzmann (softmax-rational) likelihood of demonstrations."""

from __future__ import annotations

import jax.numpy as jnp
from jax.scipy.special import logsumexp

__all__ = ["boltzmann_log_likelihood", "boltzmann_policy"]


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
    logits = beta * q_values
    return jnp.exp(logits - logsumexp(logits, axis=-1, keepdims=True))


def boltzmann_log_likelihood(q_values, demonstrations, beta):
    """``sum_i [beta Q(s_i, a_i) - logsumexp_a beta Q(s_i, a)]`` (paper, Eq. 4).

    Computed with ``logsumexp`` so that it stays finite for any finite ``beta * Q``.

    Parameters
    ----------
    q_values : Array, shape (S, A)
    demonstrations : Demonstrations
        ``state`` and ``action`` of shape (N,).
    beta : float
        Rationality.

    Returns
    -------
    Array, shape ()
    """
    logits = beta * q_values[demonstrations.state]
    chosen = jnp.take_along_axis(logits, demonstrations.action[:, None], axis=-1)[:, 0]
    return jnp.sum(chosen - logsumexp(logits, axis=-1))
