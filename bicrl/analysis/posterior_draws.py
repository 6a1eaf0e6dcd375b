"""Posterior draws of the constraints and penalty, read for planning, and the posterior-mean quantities built from them.

:func:`posterior_draws` thins a posterior's draws evenly (every chain alike) into a
:class:`PosteriorDraws`; :func:`expected_rewards` and :func:`constraint_probabilities` are
the posterior means that :mod:`bicrl.analysis.planning` plans with and
:mod:`bicrl.analysis.policy_evaluation` evaluates against. Deterministic: no random number
is drawn.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bicrl.model.bicrl_model import CONSTRAINTS_SITE, PENALTY_SITE

__all__ = [
    "DEFAULT_PLANNING_DRAWS",
    "PosteriorDraws",
    "check_draws",
    "constraint_probabilities",
    "expected_rewards",
    "posterior_draws",
]

DEFAULT_PLANNING_DRAWS = 1000


class PosteriorDraws(NamedTuple):
    """Posterior draws of the constraints and penalty, flattened over chains.

    Attributes
    ----------
    constraints : ndarray, shape (D, S), bool
        Chain-major: the draws of chain 0, then of chain 1, ...
    penalty : ndarray, shape (D,), float64
    n_chains : int
        ``D`` is a multiple of it (for Monte Carlo standard errors).
    """

    constraints: np.ndarray
    penalty: np.ndarray
    n_chains: int = 1


def posterior_draws(tree, max_draws: int = DEFAULT_PLANNING_DRAWS) -> PosteriorDraws:
    """The posterior's draws, evenly thinned (every chain alike) to at most ``max_draws`` (at least one a chain).

    Parameters
    ----------
    tree : xarray.DataTree
        With a ``posterior`` group holding ``constraints`` and ``penalty``.
    max_draws : int
        At least 1.

    Raises
    ------
    ValueError
        If ``max_draws`` is not a positive integer.
    """
    if isinstance(max_draws, bool) or not isinstance(max_draws, (int, np.integer)) or max_draws < 1:
        raise ValueError(f"max_draws must be a positive integer, got {max_draws!r}")
    posterior = tree["posterior"]
    n_chains, n_draws = posterior.sizes["chain"], posterior.sizes["draw"]
    # Every chain keeps as many draws (at least one), every step-th.
    step = math.ceil(n_draws / max(1, max_draws // n_chains))
    kept = np.arange(0, n_draws, step)
    constraints = np.asarray(posterior[CONSTRAINTS_SITE].values)[:, kept].reshape(n_chains * kept.size, -1)
    penalty = np.asarray(posterior[PENALTY_SITE].values, dtype=np.float64)[:, kept].reshape(-1)
    return PosteriorDraws(constraints.astype(bool), penalty, int(n_chains))


def check_draws(draws: PosteriorDraws, n_states: int) -> None:
    """Check that ``draws`` fit an MDP of ``n_states`` states.

    Raises
    ------
    ValueError
        On shapes that do not fit, a non-finite penalty, or ``n_chains`` not dividing the draws.
    """
    constraints, penalty = np.asarray(draws.constraints), np.asarray(draws.penalty)
    if constraints.ndim != 2 or constraints.shape[1] != n_states or constraints.shape[0] < 1:
        raise ValueError(f"draws.constraints must have shape (D, {n_states}) with D >= 1, got {constraints.shape}")
    if penalty.shape != (constraints.shape[0],):
        raise ValueError(f"draws.penalty must have shape ({constraints.shape[0]},), got {penalty.shape}")
    if not np.all(np.isfinite(penalty)):
        raise ValueError("draws.penalty must be finite")
    if draws.n_chains < 1 or constraints.shape[0] % draws.n_chains:
        raise ValueError(f"draws.n_chains = {draws.n_chains} does not divide the {constraints.shape[0]} draws")


def expected_rewards(rewards, draws: PosteriorDraws) -> np.ndarray:
    """The posterior-mean constrained reward ``Rbar(s) = E[R'_theta(s) | D]``, shape (S,), float64.

    ``(1 - P(C_s = 1 | D)) R(s) + E[C_s r_p | D]``, as the mean over the draws.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    check_draws(draws, rewards.size)
    return np.where(draws.constraints, np.asarray(draws.penalty, np.float64)[:, None], rewards).mean(axis=0)


def constraint_probabilities(draws: PosteriorDraws) -> np.ndarray:
    """``P(C_s = 1 | D)`` of each state, shape (S,), the mean over the draws."""
    return np.asarray(draws.constraints, dtype=np.float64).mean(axis=0)
