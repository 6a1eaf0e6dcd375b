"""Value iteration on a :class:`~bicrl.model.mdp.TabularMDP` with state rewards.

The Bellman backup used everywhere in bicrl is

    Q(s, a) = R'(s) + gamma * sum_k prob[s, a, k] * V(next_state[s, a, k])    (s non-terminal)
    Q(s, a) = R'(s)                                                            (s terminal)
    V(s)    = max_a Q(s, a)

with ``R'`` the constrained reward of :func:`constrained_rewards`. Value iteration
stops when the sup-norm Bellman residual ``max_s |V_new(s) - V(s)|`` falls to
``tolerance * (1 + max_s |V(s)|)`` (a relative tolerance, so that float32 can reach
it at any reward scale); the error of ``V`` is then at most ``gamma / (1 - gamma)``
times that residual. It accepts a warm start (any initial ``V`` converges, the
backup being a gamma-contraction): the sampler passes the value function of its
current state, which cuts the number of sweeps several-fold after a one-state change.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import lax

from bicrl.model.mdp import TabularMDP

__all__ = [
    "ValueIterationResult",
    "bellman_q_values",
    "bellman_sweep",
    "constrained_rewards",
    "convergence_threshold",
    "default_tolerance",
    "value_iteration",
    "DEFAULT_MAX_ITERATIONS",
]

DEFAULT_MAX_ITERATIONS = 20_000


class ValueIterationResult(NamedTuple):
    """Output of :func:`value_iteration`.

    Attributes
    ----------
    values : Array, shape (S,)
        The value function ``V`` after the last sweep.
    q_values : Array, shape (S, A)
        ``Q`` computed from the value function before the last sweep (so that
        ``values == max(q_values, axis=1)`` on non-terminal states).
    iterations : Array, shape (), int32
        Number of Bellman sweeps done.
    residual : Array, shape ()
        Sup-norm change of ``V`` in the last sweep.
    converged : Array, shape (), bool
        Whether the residual reached the tolerance before ``max_iterations``.
        A caller must not trust ``values`` or ``q_values`` when this is False.
    """

    values: jnp.ndarray
    q_values: jnp.ndarray
    iterations: jnp.ndarray
    residual: jnp.ndarray
    converged: jnp.ndarray


def constrained_rewards(rewards, constraints, penalty):
    """The constrained reward ``R'(s) = penalty if constraints[s] else rewards[s]``.

    This is the reward of the paper's experiments: a constraint state's nominal reward
    is *replaced* by the penalty ``r_p`` (not added to it), so that a plain MDP solver
    gives the Lagrangian policy of the CMDP for any ``(C, r_p)``.

    Parameters
    ----------
    rewards : Array, shape (S,)
    constraints : Array, shape (S,), int or bool
    penalty : Array, shape ()

    Returns
    -------
    Array, shape (S,)
    """
    return jnp.where(constraints.astype(bool), penalty, rewards).astype(rewards.dtype)


def bellman_q_values(mdp: TabularMDP, rewards, values):
    """One Bellman backup ``Q = R' + gamma * P V`` (no future for terminal states).

    Parameters
    ----------
    mdp : TabularMDP
    rewards : Array, shape (S,)
    values : Array, shape (S,)

    Returns
    -------
    q_values : Array, shape (S, A)
    """
    expected_next_value = jnp.sum(mdp.prob * values[mdp.next_state], axis=-1)
    future = jnp.where(mdp.terminal[:, None], 0.0, mdp.gamma * expected_next_value)
    return rewards[:, None] + future


def default_tolerance(dtype) -> float:
    """Relative tolerance of :func:`value_iteration`: 1e-10 in float64, 1e-6 in float32."""
    return 1e-10 if jnp.dtype(dtype) == jnp.float64 else 1e-6


def bellman_sweep(mdp: TabularMDP, rewards, values):
    """One sweep of value iteration: ``(max_a Q, Q)`` with ``Q = bellman_q_values(mdp, rewards, values)``.

    Returns
    -------
    new_values : Array, shape (S,)
    q_values : Array, shape (S, A)
    """
    q_values = bellman_q_values(mdp, rewards, values)
    return jnp.max(q_values, axis=-1), q_values


def convergence_threshold(values, tolerance: float):
    """The residual at which value iteration stops: ``tolerance * (1 + max_s |V(s)|)``."""
    return tolerance * (1.0 + jnp.max(jnp.abs(values)))


def value_iteration(
    mdp: TabularMDP,
    rewards,
    initial_values=None,
    tolerance: float | None = None,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
) -> ValueIterationResult:
    """Solve ``V = max_a Q(., a)`` by value iteration, optionally warm-started.

    Jit- and vmap-able (``tolerance`` and ``max_iterations`` are static). Under
    ``vmap`` the loop runs until the slowest member converges.

    Parameters
    ----------
    mdp : TabularMDP
    rewards : Array, shape (S,)
        State rewards to plan with (typically :func:`constrained_rewards`).
    initial_values : Array, shape (S,), optional
        Warm start; defaults to ``rewards`` (exact on terminal states).
    tolerance : float, optional
        Relative sup-norm residual at which to stop; :func:`default_tolerance` of the
        reward dtype by default.
    max_iterations : int
        Sweeps after which to give up; ``converged`` is then False.

    Returns
    -------
    ValueIterationResult
    """
    rewards = jnp.asarray(rewards)
    if tolerance is None:
        tolerance = default_tolerance(rewards.dtype)
    values = rewards if initial_values is None else jnp.asarray(initial_values, rewards.dtype)

    def not_done(carry):
        values, q_values, iteration, residual = carry
        return (residual > convergence_threshold(values, tolerance)) & (iteration < max_iterations)

    def body(carry):
        values, _, iteration, _ = carry
        new_values, q_values = bellman_sweep(mdp, rewards, values)
        residual = jnp.max(jnp.abs(new_values - values))
        return new_values, q_values, iteration + 1, residual

    first_values, first_q = bellman_sweep(mdp, rewards, values)
    first_residual = jnp.max(jnp.abs(first_values - values))
    carry = (first_values, first_q, jnp.asarray(1, jnp.int32), first_residual)
    values, q_values, iterations, residual = lax.while_loop(not_done, body, carry)
    converged = residual <= convergence_threshold(values, tolerance)
    return ValueIterationResult(values, q_values, iterations, residual, converged)
