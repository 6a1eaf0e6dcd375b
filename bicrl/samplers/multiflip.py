"""Informed multi-bit flips: each bit flipped with its scaled Gibbs probability, one batch a step.

:class:`InformedMultiFlip` (registry name ``multiflip``) is :class:`~bicrl.samplers.informed.InformedFlip`
with another constraint move: the product proposal of :func:`product_flip_proposal`,
corrected by :func:`product_flip_outcome`. Its batch of ``n + 1`` solves, its cache,
its penalty moves and its Beta Gibbs step are those of the informed kernel.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from bicrl.model.bicrl_model import CONSTRAINTS_SITE, bicrl_model
from bicrl.samplers.density import bit_log_priors
from bicrl.samplers.informed import InformedFlip
from bicrl.samplers.informed_proposals import FlipOutcome, FlipProposal, informed_log_weights, neighbour_log_weights

__all__ = ["InformedMultiFlip", "product_flip_outcome", "product_flip_proposal", "product_log_proposal"]


def product_log_proposal(log_ratios, flips, scale: float):
    """Log probability of flipping exactly the bits ``flips`` under the product proposal.

    Bit ``k`` flips independently with probability ``scale * sigmoid(log_ratios[k])``, its
    Gibbs probability of being the other value (scaled).

    Parameters
    ----------
    log_ratios : Array, shape (n,)
        ``log pi(flip_k x) - log pi(x)``; NaN counts as ``-inf`` (never flip).
    flips : Array, shape (n,), bool
    scale : float
        In (0, 1].

    Returns
    -------
    Array, shape ()
    """
    log_ratios = jnp.where(jnp.isnan(log_ratios), -jnp.inf, log_ratios)
    log_flip = jnp.log(scale) + jax.nn.log_sigmoid(log_ratios)
    if scale == 1.0:
        log_stay = jax.nn.log_sigmoid(-log_ratios)
    else:
        log_stay = jnp.log1p(-scale * jax.nn.sigmoid(log_ratios))
    return jnp.sum(jnp.where(flips, log_flip, log_stay))


def product_flip_proposal(state, rng_key, flip_scale: float) -> FlipProposal:
    """Every bit flipped independently with probability ``flip_scale * sigmoid(log ratio)``."""
    constraints = state.z[CONSTRAINTS_SITE]
    # informed_log_weights are half the log ratios.
    log_ratios = 2.0 * neighbour_log_weights(state)
    flip_probability = flip_scale * jax.nn.sigmoid(log_ratios)
    flips = jax.random.uniform(rng_key, constraints.shape, state.value_function.dtype) < flip_probability
    return FlipProposal(
        site=flips,
        log_weights=log_ratios,
        flipped=jnp.where(flips, 1 - constraints, constraints),
        centre_warm=state.value_function,
        # flip_k(y) starts from V(flip_k x): one bit closer than V(x) whenever few bits flip.
        neighbour_warm=state.neighbour_values,
    )


def product_flip_outcome(state, plan, parts, flip_scale: float) -> FlipOutcome:
    """The MH ratio ``pi(y) q(y -> x) / (pi(x) q(x -> y))`` of a product flip, from ``y``'s batch."""
    centre_log_likelihood = parts.log_likelihood[0]
    neighbour_log_likelihood = parts.log_likelihood[1:]
    proposal_log_ratios = 2.0 * informed_log_weights(
        bit_log_priors(state.bit_log_prior, plan.centre[CONSTRAINTS_SITE]),
        neighbour_log_likelihood,
        centre_log_likelihood,
    )
    flips = plan.flip.site
    log_ratio = parts.log_prior[0] + centre_log_likelihood - (state.log_prior + state.log_likelihood)
    log_ratio = log_ratio + (
        product_log_proposal(proposal_log_ratios, flips, flip_scale)
        - product_log_proposal(plan.flip.log_weights, flips, flip_scale)
    )
    return FlipOutcome(
        log_ratio=log_ratio,
        log_likelihood=centre_log_likelihood,
        value_function=parts.value_function[0],
        neighbour_log_likelihood=neighbour_log_likelihood,
        neighbour_values=parts.value_function[1:],
    )


class InformedMultiFlip(InformedFlip):
    """Informed proposals that flip many bits at once: each from its scaled Gibbs probability.

    A constraint move flips every bit ``k`` independently with probability
    ``flip_scale * sigmoid(log pi(flip_k x) - log pi(x))`` (the cached neighbourhood gives
    all the log ratios) and corrects with the exact Metropolis-Hastings ratio

        pi(y) q(y -> x) / (pi(x) q(x -> y)),

    which needs ``pi(y)`` and the neighbourhood of ``y``: the same one batch of ``n + 1``
    solves per step as :class:`InformedFlip`. Bits the data leave alone (ratio near 1)
    are redrawn about every other step instead of every ``n`` steps; for independent
    bits the ratio is exactly 1. Penalty moves, the cache and the Beta Gibbs step are
    those of :class:`InformedFlip`.

    Parameters
    ----------
    flip_scale : float
        In (0, 1]: scales every flip probability (smaller: fewer bits per move, higher
        acceptance where bits interact). Default 0.5.
    penalty_jump : float
        As in :class:`InformedFlip`, but default 0.5: half the penalty moves draw from the
        prior, which lets the chain leave the ridge where the bits and the penalty must
        move together.
    model, flip_ratio, step_size, init
        As in :class:`InformedFlip`.
    """

    def __init__(
        self,
        model=bicrl_model,
        flip_scale: float = 0.5,
        flip_ratio: float = 4.0,
        step_size: float = 1.0,
        init: str = "all_off",
        penalty_jump: float = 0.5,
    ):
        super().__init__(model, flip_ratio=flip_ratio, step_size=step_size, init=init, penalty_jump=penalty_jump)
        flip_scale = float(flip_scale)
        if not (np.isfinite(flip_scale) and 0.0 < flip_scale <= 1.0):
            raise ValueError(f"flip_scale must lie in (0, 1], got {flip_scale}")
        self.flip_scale = flip_scale
        self._propose_flip = partial(product_flip_proposal, flip_scale=flip_scale)
        self._flip_outcome = partial(product_flip_outcome, flip_scale=flip_scale)
