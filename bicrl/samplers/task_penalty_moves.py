"""The moves of per-task penalties under their hierarchical prior (several tasks, one penalty each).

With ``task_penalties="hierarchical"`` (:func:`~bicrl.model.tasks.make_multitask_problem`)
the model has ``penalty`` of shape (T,) and, given ``penalty_location`` and
``penalty_spread``, each ``penalty[t] ~ TruncatedNormal(location, spread, high=0)``. Given
the bits and the two hyperparameters the tasks' penalties are conditionally independent,
and task ``t``'s conditional involves only task ``t``'s log likelihood (the union MDP has no
transition between tasks). :class:`~bicrl.samplers.gibbs.GibbsSweep` therefore

- solves the union MDP once per cell of the penalty grid with *every* task's penalty at
  that cell's midpoint: one batch of ``K`` solves gives every task's log likelihood at
  every cell (the model's ``task_log_likelihood`` site);
- draws each task's penalty from its own griddy proposal (:func:`draw_task_penalties`),
  all tasks in one solve, and accepts or refuses each task's draw by its own
  Metropolis-Hastings test (:func:`task_log_ratios`): a product of independent MH kernels,
  each exact for its task's conditional, is exact for their joint conditional;
- moves the hyperparameters, whose conditional holds only priors, by random-walk
  Metropolis: the location by a Gaussian step of sd ``spread`` (symmetric: the spread does
  not change in that move), the spread on the log scale (as ``beta_scale``'s walk,
  :mod:`~bicrl.samplers.rationality_moves`).

The cells are the same for every task (their prior is, given the hyperparameters), but
they move with the hyperparameters, so they are recomputed from each chain's current values.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bicrl.model.priors import task_penalty_prior
from bicrl.samplers import penalty_grid

__all__ = [
    "TASK_HYPER_MOVES",
    "draw_task_penalties",
    "n_tasks_of",
    "propose_location",
    "task_cells",
    "task_log_ratios",
    "task_prior_log_probs",
]

# Moves of the location and of the spread each, per Gibbs sweep: each costs one warm solve that
# stops at once (the rewards do not change), and the hyperparameters' conditional is cheap to mix.
TASK_HYPER_MOVES = 4


def n_tasks_of(model_kwargs) -> int | None:
    """``T`` of a model with per-task penalties (a ``task_membership`` of shape (S, T)), else None."""
    membership = model_kwargs.get("task_membership")
    return None if membership is None else int(membership.shape[-1])


def propose_location(rng_key, location, spread):
    """A Gaussian random-walk proposal of the location, sd ``spread`` (symmetric for a fixed spread).

    Parameters
    ----------
    rng_key : jax.random key
        Used once.
    location, spread : Array, shape ()

    Returns
    -------
    Array, shape ()
    """
    # Steps of the prior's own width: the location's conditional given T penalties has an sd of
    # about spread / sqrt(T), so a step of one spread is neither a crawl nor mostly refused.
    return location + spread * jax.random.normal(rng_key, jnp.shape(location), jnp.result_type(location))


def task_cells(location, spread, grid_size: int, dtype):
    """Midpoints, in prior quantile, of the ``grid_size`` cells of one chain's task prior, shape (K,)."""
    return penalty_grid.penalty_cells(task_penalty_prior(location, spread), grid_size, dtype)


def task_prior_log_probs(location, spread, penalty):
    """``log p(penalty[t] | location, spread)`` of one chain, shape (T,) (``-inf`` above 0)."""
    return task_penalty_prior(location, spread).log_prob(penalty)


def draw_task_penalties(key_cell, key_within, scaled_grid_ll, penalty, location, spread, dtype):
    """Each task's griddy independence proposal, for one chain.

    Parameters
    ----------
    key_cell, key_within : jax.random key
        Each used once (split into one key per task).
    scaled_grid_ll : Array, shape (K, T)
        ``t l_{j, task}``: the tempered log likelihood of each task at each cell.
    penalty : Array, shape (T,)
        The current penalties.
    location, spread : Array, shape ()
        The hyperparameters (fixed during the move).
    dtype : floating dtype

    Returns
    -------
    drawn : Array, shape (T,)
    drawn_cell : Array of int32, shape (T,)
    log_correction : Array, shape (T,)
        ``log q(r) - log q(r')`` without the prior (it cancels against the target's prior
        ratio): ``[t l_j(r) - logsumexp] - [t l_j(r') - logsumexp]``.
    """
    prior = task_penalty_prior(location, spread)
    grid_size, n_tasks = scaled_grid_ll.shape
    keys_cell = jax.random.split(key_cell, n_tasks)
    keys_within = jax.random.split(key_within, n_tasks)
    drawn, drawn_cell = jax.vmap(
        lambda kc, kw, ll: penalty_grid.draw_from_grid(kc, kw, ll, prior, dtype), in_axes=(0, 0, 1)
    )(keys_cell, keys_within, scaled_grid_ll)
    current_cell = penalty_grid.grid_cell(prior, penalty, grid_size, dtype)
    density = jax.vmap(penalty_grid.log_grid_density, in_axes=(1, 0))
    log_correction = density(scaled_grid_ll, current_cell) - density(scaled_grid_ll, drawn_cell)
    return drawn, drawn_cell, log_correction


def task_log_ratios(temperature, new_task_ll, task_ll, log_correction):
    """Each task's Metropolis-Hastings log ratio of a griddy draw, shape (..., T); NaN becomes ``-inf``.

    ``t [l_t(r'_t) - l_t(r_t)] + log_correction_t``: the prior cancels (see
    :func:`draw_task_penalties`), and tasks do not interact given the bits and the hyperparameters.
    """
    log_ratio = temperature * (new_task_ll - task_ll) + log_correction
    return jnp.where(jnp.isnan(log_ratio), -jnp.inf, log_ratio)
