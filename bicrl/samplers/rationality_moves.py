"""The Metropolis move of a latent rationality ``beta``: a Gaussian random walk on ``log(beta)``.

With a ``beta_prior`` (:func:`~bicrl.model.bicrl_model`) the rationality is a latent site.
Given the bits and the penalty the rewards, and so the Q values, do not depend on
``beta``: a beta move's solve is warm-started at the converged value function of the same
rewards and stops after one sweep. Only the Boltzmann likelihood and the prior change.

The walk is on the log scale, so that a proposal is always positive and its steps are
relative (the likelihood's curvature in ``beta`` scales with ``1 / beta^2``). In the
variable ``beta`` the proposal density is ``q(beta' | beta) = N(log beta'; log beta,
s^2) / beta'``, so the Metropolis-Hastings ratio of the target in ``beta`` gains the
log-Jacobian ``log beta' - log beta`` (:func:`propose_log_rationality`).

Grid Walk makes one such move every step; :class:`~bicrl.samplers.gibbs.GibbsSweep`
makes :data:`RATIONALITY_MOVES` at the start of every sweep (before the penalty grid,
whose log likelihoods depend on ``beta``).

With a hierarchical rationality (a ``beta_scale_prior``: the latent site ``beta_scale``,
each ``beta_d / beta_scale ~ beta_prior``) the shared scale gets the same walk on
``log(beta_scale)``, after the betas' moves, as many times: given the betas its
conditional holds only priors (``p(scale) prod_d p(beta_d | scale)``), the likelihood does
not change and its solve, warm-started at the same rewards, stops at once.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bicrl.model.bicrl_model import RATIONALITY_SCALE_SITE, RATIONALITY_SITE
from bicrl.samplers.density import abstract_trace

__all__ = [
    "RATIONALITY_MOVES",
    "RATIONALITY_STEP_SIZE",
    "propose_log_rationality",
    "rationality_prior_of",
    "rationality_scale_prior_of",
]

# Standard deviation of the walk on log(beta): of the order of the posterior sd of log(beta)
# with tens to hundreds of pairs (a step far smaller crawls, one far larger is mostly refused).
# Not a kernel setting: the move is the same for every kernel that makes it.
RATIONALITY_STEP_SIZE = 0.5
# Beta moves per Gibbs sweep: each costs one warm solve (one sweep of value iteration), a small
# share of a sweep's S bit visits, and several make the rationality mix as fast as the bits.
RATIONALITY_MOVES = 4


def propose_log_rationality(rng_key, beta, step_size: float = RATIONALITY_STEP_SIZE):
    """A proposal ``beta' = beta * exp(step_size * N(0, 1))`` and its log-Jacobian correction.

    Parameters
    ----------
    rng_key : jax.random key
        Used once, for one normal per entry of ``beta``.
    beta : Array, shape (...)
        Current rationality, > 0.
    step_size : float
        Standard deviation of the walk on ``log(beta)``.

    Returns
    -------
    proposal : Array, shape (...)
    log_correction : Array, shape (...)
        ``log q(beta | beta') - log q(beta' | beta) = log beta' - log beta``.
    """
    beta = jnp.asarray(beta)
    step = step_size * jax.random.normal(rng_key, beta.shape, beta.dtype)
    return beta * jnp.exp(step), step


def rationality_prior_of(model, model_args, model_kwargs):
    """The prior of the model's latent ``beta`` site, or None when the rationality is fixed.

    Read from an abstract trace of the model (:func:`jax.eval_shape`): an eager run would
    compile value iteration op by op. Under a hierarchical prior it is the conditional
    prior given the trace's (abstract) ``beta_scale``: only its shapes are meaningful.
    """
    return _site_prior(RATIONALITY_SITE, model, model_args, model_kwargs)


def rationality_scale_prior_of(model, model_args, model_kwargs):
    """The prior of the model's latent ``beta_scale`` site, or None without a hierarchical rationality."""
    return _site_prior(RATIONALITY_SCALE_SITE, model, model_args, model_kwargs)


def _site_prior(name, model, model_args, model_kwargs):
    """The distribution of the latent sample site ``name`` in an abstract trace, or None without one."""
    site = abstract_trace(model, model_args, model_kwargs).get(name)
    return None if site is None or site["type"] != "sample" else site["fn"]
