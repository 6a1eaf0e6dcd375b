"""The Boltzmann policy of many parameter draws at once: one solve per draw, in fixed-size blocks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from bicrl.model.blocks import map_in_blocks
from bicrl.model.likelihood import boltzmann_log_policy
from bicrl.model.mdp import TabularMDP
from bicrl.model.planning import constrained_rewards, transition_table, value_iteration

__all__ = ["log_policies_of_draws"]

SOLVE_BLOCK = 64
"""Draws solved per call: the program depends on the MDP only, not on the number of draws."""


def log_policies_of_draws(mdp: TabularMDP, constraints, penalty, beta: float) -> tuple[np.ndarray, np.ndarray]:
    """``log pi(a | s)`` under every draw ``(C_d, r_d)``, by value iteration on the constrained MDP.

    Parameters
    ----------
    mdp : TabularMDP
    constraints : array_like, shape (D, S), 0/1
    penalty : array_like, shape (D,)
    beta : float or array_like, shape (D,)
        Boltzmann rationality: one for every draw, or each draw's (a latent ``beta``).

    Returns
    -------
    log_policy : numpy.ndarray, shape (D, S, A)
        NaN at a draw whose value iteration did not converge.
    converged : numpy.ndarray of bool, shape (D,)
    """
    table = transition_table(mdp)

    dtype = np.asarray(mdp.rewards).dtype

    def solve_block(bits, penalties, *betas):
        # One beta per draw where the rationality was latent; else the run's one beta, a constant.
        def one_draw(constraints_of_draw, penalty_of_draw, beta_of_draw=beta):
            rewards = constrained_rewards(mdp.rewards, constraints_of_draw, penalty_of_draw)
            solution = value_iteration(mdp, rewards, table=table)
            log_policy = boltzmann_log_policy(solution.q_values, beta_of_draw)
            return jnp.where(solution.converged, log_policy, jnp.nan), solution.converged

        return jax.vmap(one_draw)(bits, penalties, *betas)

    per_draw_beta = () if np.ndim(beta) == 0 else (np.asarray(beta, dtype),)
    return map_in_blocks(
        jax.jit(solve_block),
        np.asarray(constraints, np.int32),
        np.asarray(penalty, dtype),
        *per_draw_beta,
        block=SOLVE_BLOCK,
    )
