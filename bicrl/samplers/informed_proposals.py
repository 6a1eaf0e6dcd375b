"""The constraint move of :class:`~bicrl.samplers.informed.InformedFlip`: a locally balanced single-bit flip.

The proposal draws bit ``k`` with probability ``softmax`` of the weights
``log sqrt(pi(flip_k x) / pi(x))`` (:func:`informed_log_weights`); the move's exact MH
ratio is ``Z(x) / Z(y)`` (:func:`informed_log_acceptance`). A constraint move is a pair of
functions, as NumPyro's ``HMCGibbs`` takes its Gibbs proposal: one draws it before the batch
of solves (:func:`single_flip_proposal`, a :class:`FlipProposal`), one evaluates it on the
batch (:func:`single_flip_outcome`, a :class:`FlipOutcome`);
:class:`~bicrl.samplers.multiflip.InformedMultiFlip` swaps in its product flips. They live
apart from the kernel, which runs the batch, the penalty moves and the cache, so that each
module has one job.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp

from bicrl.model.bicrl_model import CONSTRAINTS_SITE
from bicrl.samplers.density import bit_log_priors

__all__ = [
    "FlipOutcome",
    "FlipProposal",
    "informed_log_acceptance",
    "informed_log_weights",
    "neighbour_log_weights",
    "single_flip_outcome",
    "single_flip_proposal",
]


def informed_log_weights(bit_log_prior_change, neighbour_log_likelihood, log_likelihood):
    """Log proposal weights ``log sqrt(pi(y_k) / pi(x))`` of the ``n`` one-bit neighbours.

    Parameters
    ----------
    bit_log_prior_change : Array, shape (n,)
        ``log P(y_k) - log P(x)`` (see :func:`~bicrl.samplers.density.bit_log_priors`).
    neighbour_log_likelihood : Array, shape (n,)
    log_likelihood : Array, shape ()
        Of ``x``.

    Returns
    -------
    Array, shape (n,)
        NaN entries (a neighbour whose value iteration failed) become ``-inf``: zero weight.
        The proposal probabilities are ``softmax`` of these weights.
    """
    log_weights = 0.5 * (bit_log_prior_change + neighbour_log_likelihood - log_likelihood)
    return jnp.where(jnp.isnan(log_weights), -jnp.inf, log_weights)


def informed_log_acceptance(log_weights_current, log_weights_proposal):
    """Log Metropolis-Hastings ratio ``log Z(x) - log Z(y)`` of a locally balanced flip.

    Parameters
    ----------
    log_weights_current, log_weights_proposal : Array, shape (n,)
        :func:`informed_log_weights` of the current state ``x`` and of the proposal ``y``.

    Returns
    -------
    Array, shape ()
        ``-inf`` (reject) where the ratio is undefined.
    """
    log_ratio = logsumexp(log_weights_current) - logsumexp(log_weights_proposal)
    return jnp.where(jnp.isnan(log_ratio), -jnp.inf, log_ratio)


class FlipProposal(NamedTuple):
    """A chain's constraint move, drawn before the move kind is known.

    ``site``: the flipped bit (single flips) or the flip mask (product flips);
    ``log_weights``: the proposal's log weights, resp. log ratios, at the current state;
    ``centre_warm``, ``neighbour_warm``: warm starts of the proposal and its neighbours.
    """

    site: jnp.ndarray
    log_weights: jnp.ndarray
    flipped: jnp.ndarray
    centre_warm: jnp.ndarray
    neighbour_warm: jnp.ndarray


class FlipOutcome(NamedTuple):
    """A constraint move evaluated on its batch: its log MH ratio and the proposal's cache."""

    log_ratio: jnp.ndarray
    log_likelihood: jnp.ndarray
    value_function: jnp.ndarray
    neighbour_log_likelihood: jnp.ndarray
    neighbour_values: jnp.ndarray


def neighbour_log_weights(state):
    """:func:`informed_log_weights` of the current state's cached neighbourhood."""
    constraints = state.z[CONSTRAINTS_SITE]
    return informed_log_weights(
        bit_log_priors(state.bit_log_prior, constraints), state.neighbour_log_likelihood, state.log_likelihood
    )


def single_flip_proposal(state, rng_key) -> FlipProposal:
    """One bit, drawn with probability ``softmax`` of the locally balanced weights."""
    constraints = state.z[CONSTRAINTS_SITE]
    log_weights = neighbour_log_weights(state)
    site = jax.random.categorical(rng_key, log_weights)
    # A flip's neighbour flip_k(y) starts from V(flip_k x) + V(y) - V(x), exact when the
    # two flips do not interact (most pairs): fewer sweeps for the slowest member of the
    # batch, which sets the batch's cost. A penalty move's neighbours start from the
    # cached neighbours' (same bits, nearby penalty).
    proposal_values = state.neighbour_values[site]
    additive_warm = state.neighbour_values + (proposal_values - state.value_function)
    additive_warm = additive_warm.at[site].set(state.value_function)
    return FlipProposal(
        site=site,
        log_weights=log_weights,
        flipped=constraints.at[site].set(1 - constraints[site]),
        centre_warm=proposal_values,
        neighbour_warm=additive_warm,
    )


def single_flip_outcome(state, plan, parts) -> FlipOutcome:
    """The exact MH ratio ``Z(x) / Z(y)`` of a single flip, from one value per state.

    ``y``'s likelihood is its cached neighbour entry, and ``y``'s neighbour ``site`` is ``x`` itself.
    """
    site = plan.flip.site
    flip_log_likelihood = state.neighbour_log_likelihood[site]
    neighbour_log_likelihood = parts.log_likelihood[1:].at[site].set(state.log_likelihood)
    flip_log_weights = informed_log_weights(
        bit_log_priors(state.bit_log_prior, plan.centre[CONSTRAINTS_SITE]),
        neighbour_log_likelihood,
        flip_log_likelihood,
    )
    return FlipOutcome(
        log_ratio=informed_log_acceptance(plan.flip.log_weights, flip_log_weights),
        log_likelihood=flip_log_likelihood,
        value_function=state.neighbour_values[site],
        neighbour_log_likelihood=neighbour_log_likelihood,
        neighbour_values=parts.value_function[1:].at[site].set(state.value_function),
    )
