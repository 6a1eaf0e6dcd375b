"""The griddy conditional of the penalty: cells of equal prior mass, a draw from it, its density.

Given the bits, the penalty's conditional is one-dimensional. :class:`~bicrl.samplers.gibbs.GibbsSweep`
evaluates the log likelihood ``l_j`` at the midpoints (in prior quantile) of ``K`` cells of
equal prior mass and proposes from ``q(r) ∝ prior(r) exp(t l_j(r))``, ``j(r)`` the cell of
``r`` and ``t`` the likelihood's temperature. These are the pieces of that proposal, for one
chain (the kernel vmaps them).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["draw_from_grid", "grid_cell", "has_quantiles", "log_grid_density", "penalty_cells", "validate_grid_size"]


def validate_grid_size(grid_size) -> int:
    """Check the number of penalty cells; return it as an int.

    Raises
    ------
    ValueError
        Unless it is an integer >= 2.
    """
    if isinstance(grid_size, bool) or not isinstance(grid_size, (int, np.integer)) or grid_size < 2:
        raise ValueError(f"grid_size must be an integer >= 2, got {grid_size!r}")
    return int(grid_size)


def has_quantiles(prior) -> bool:
    """Whether ``prior`` has a working ``cdf`` and ``icdf`` (checked on the host)."""
    try:
        # Eager even inside the kernel's jitted init: the answer picks the program.
        with jax.ensure_compile_time_eval():
            middle = prior.icdf(jnp.asarray(0.5))
            back = prior.cdf(middle)
    except (NotImplementedError, AttributeError, TypeError, ValueError):
        return False
    return bool(np.isfinite(np.asarray(middle)) and abs(float(back) - 0.5) < 1e-3)


def penalty_cells(prior, grid_size: int, dtype):
    """Midpoints, in prior quantile, of ``grid_size`` cells of equal prior mass.

    Parameters
    ----------
    prior : numpyro Distribution
        With ``icdf``.
    grid_size : int
    dtype : floating dtype

    Returns
    -------
    Array, shape (grid_size,)
        ``icdf((j + 1/2) / grid_size)``.
    """
    quantiles = (jnp.arange(grid_size, dtype=dtype) + 0.5) / grid_size
    return jnp.asarray(prior.icdf(quantiles), dtype)


def grid_cell(prior, penalty, grid_size: int, dtype):
    """The cell ``j(r)`` of ``penalty``: ``floor(cdf(r) K)``, clipped to ``[0, K - 1]`` (int32, same shape)."""
    quantile = jnp.asarray(prior.cdf(penalty), dtype)
    return jnp.clip(jnp.floor(quantile * grid_size).astype(jnp.int32), 0, grid_size - 1)


def draw_from_grid(key_cell, key_within, scaled_log_likelihood, prior, dtype):
    """Draw ``r ~ q``: a cell from ``softmax(scaled_log_likelihood)``, then the prior truncated to it.

    Parameters
    ----------
    key_cell, key_within : jax.random key
        Each used once.
    scaled_log_likelihood : Array, shape (K,)
        ``t l_j`` at the cells (``-inf``: no weight).
    prior : numpyro Distribution
        With ``cdf`` and ``icdf``.
    dtype : floating dtype

    Returns
    -------
    penalty : Array, shape ()
    cell : Array of int32, shape ()
    """
    grid_size = scaled_log_likelihood.shape[-1]
    cell = jax.random.categorical(key_cell, scaled_log_likelihood)
    within = jax.random.uniform(key_within, (), dtype)
    tiny, top = jnp.finfo(dtype).tiny, 1.0 - jnp.finfo(dtype).epsneg
    quantile = jnp.clip((cell + within) / grid_size, tiny, top)
    return jnp.asarray(prior.icdf(quantile), dtype), cell.astype(jnp.int32)


def log_grid_density(scaled_log_likelihood, cell):
    """``log q(r) - log prior(r) - log K`` for ``r`` in ``cell``: ``t l_j - logsumexp(t l)``.

    Parameters
    ----------
    scaled_log_likelihood : Array, shape (K,)
    cell : Array of int, shape ()

    Returns
    -------
    Array, shape ()
        ``-inf`` (or NaN) where the cell or the whole grid has no weight.
    """
    return scaled_log_likelihood[cell] - jax.nn.logsumexp(scaled_log_likelihood)
