"""Warm-up restarts of trapped chains: a bound on the posterior mass of a chain's region.

The posterior mass of any set of states is at most the largest likelihood in it (the prior
of the set is at most 1), and the whole posterior mass is at least that of one chain's bits
with the penalty integrated out, ``P(C) * mean_j exp(l_j)`` over its penalty grid of cells of
equal prior mass (:mod:`bicrl.samplers.penalty_grid`). So with
``U_c = max(l(C_c, r_c), max_j l_j(C_c))`` and ``E_c = log P(C_c) + logmeanexp_j l_j(C_c)``:

    mass(region of chain c) / mass(posterior) <= exp(U_c - max_d E_d).

A chain whose bound is below a small share is taken to sit in a region that holds almost
none of the posterior, and is restarted from the state of a chain drawn uniformly from the
others. The bound takes the chain's current point as the best of its region, which is what
its warm-up has found. Used by :meth:`bicrl.samplers.gibbs.GibbsSweep.check_chains`.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

__all__ = ["log_bits_prior", "log_mass_bounds", "restart_sources"]


def log_bits_prior(constraints, beta_prior, log_prior, penalty_log_prior):
    """``log P(C)`` of every chain's bits, with a shared Beta probability integrated out.

    Parameters
    ----------
    constraints : Array, shape (C, S)
    beta_prior : (a, b) or None
        The Beta prior of the shared probability (then ``P(C)`` is Beta-binomial), or None
        for independent bits.
    log_prior : Array, shape (C,)
        The chains' log priors (bits and penalty), used when ``beta_prior`` is None.
    penalty_log_prior : Array, shape (C,)
        The penalty's part of ``log_prior``.

    Returns
    -------
    Array, shape (C,)
    """
    if beta_prior is None:
        return log_prior - penalty_log_prior
    a, b = beta_prior
    n_states = constraints.shape[-1]
    n_on = jnp.sum(constraints, axis=-1).astype(log_prior.dtype)
    # B(a + k, b + S - k) / B(a, b) through log-gammas, the constants on the host: JAX's betaln
    # is about 1,450 XLA operations (bicrl.model.lean_beta), and the bound needs no such accuracy.
    constant = math.lgamma(a + b + n_states) + math.lgamma(a) + math.lgamma(b) - math.lgamma(a + b)
    gammaln = jax.scipy.special.gammaln
    return gammaln(a + n_on) + gammaln(b + n_states - n_on) - jnp.asarray(constant, log_prior.dtype)


def log_mass_bounds(log_likelihood, grid_log_likelihood, bits_log_prior):
    """``U_c - max_d E_d`` for every chain (module docstring).

    Parameters
    ----------
    log_likelihood : Array, shape (C,)
        At each chain's current state.
    grid_log_likelihood : Array, shape (C, K)
        At the penalty grid of each chain's current bits.
    bits_log_prior : Array, shape (C,)
        :func:`log_bits_prior`.

    Returns
    -------
    Array, shape (C,)
        NaN where the chain's own likelihood is NaN. The chain of the largest ``E_d`` has a
        bound >= -log P(C_d) >= 0.
    """
    n_grid = grid_log_likelihood.shape[1]
    log_evidence = bits_log_prior + jax.scipy.special.logsumexp(grid_log_likelihood, axis=1) - jnp.log(n_grid)
    log_evidence = jnp.where(jnp.isnan(log_evidence), -jnp.inf, log_evidence)
    upper = jnp.maximum(log_likelihood, jnp.max(grid_log_likelihood, axis=1))
    return jnp.asarray(upper - jnp.max(log_evidence), log_likelihood.dtype)


def restart_sources(keys, log_mass_bound, restart_mass: float):
    """The chain whose state each chain takes: its own, or one drawn from the untrapped ones.

    Parameters
    ----------
    keys : Array, shape (C,)
        The chains' keys; a key folded from each draws its source.
    log_mass_bound : Array, shape (C,)
    restart_mass : float
        A chain is trapped when its bound is below ``log(restart_mass)``. A NaN bound (a
        chain whose solves failed) is no evidence of anything: that chain stays.

    Returns
    -------
    source : Array, shape (C,) int
    trapped : Array, shape (C,) bool
    """
    n_chains = log_mass_bound.shape[0]
    trapped = (log_mass_bound < jnp.log(restart_mass)) & ~jnp.isnan(log_mass_bound)
    noise = jax.vmap(lambda key: jax.random.gumbel(jax.random.fold_in(key, 7), (n_chains,), log_mass_bound.dtype))(keys)
    drawn = jnp.argmax(jnp.where(trapped[None, :], -jnp.inf, noise), axis=1)
    return jnp.where(trapped, drawn, jnp.arange(n_chains)), trapped
