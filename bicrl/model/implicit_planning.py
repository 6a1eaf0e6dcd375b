"""Differentiable value iteration: implicit gradients of the Bellman fixed point.

:func:`~bicrl.model.planning.value_iteration` is a tolerance-based ``lax.while_loop``,
and reverse-mode autodiff does not go through a ``while_loop``, so gradient-based
samplers (NUTS / HMC on the ``penalty`` site) cannot use it as is. This module gives

- :func:`value_iteration_implicit`: the same forward solve (it calls
  ``value_iteration``), with a ``jax.custom_vjp`` that differentiates the fixed point
  ``V* = T(R, V*)`` implicitly; the backward pass is a second, linear fixed-point
  iteration (the adjoint system), as cheap as a cold solve of a policy evaluation.
- :func:`value_iteration_fixed_sweeps`: a fixed number of sweeps in a ``lax.scan``,
  differentiable by plain autodiff; a reference, and a fallback where forward mode is
  wanted.

The adjoint
-----------
With the greedy policy ``pi(s) = argmax_a Q*(s, a)`` (first maximiser on ties), the
fixed point satisfies, near ``R``,

    V = R + gamma * m * (P_pi V),     m = 1 - terminal,     P_pi[s, s'] = P(s' | s, pi(s)),

so ``dV/dR = A^{-1}`` with ``A = I - gamma * diag(m) P_pi``, and the returned
``Q = R[:, None] + gamma * m[:, None] * (P V)`` depends on ``R`` directly and through
``V``. For output cotangents ``(g_V, g_Q)`` the reward cotangent is

    g_R = sum_a g_Q[:, a] + lambda,     A^T lambda = h,
    h   = g_V + gamma * P^T (m * g_Q)   (the cotangent reaching V through Q)

(for a reward table ``R(s, a)``, ``V = R_pi + gamma * m * (P_pi V)`` with
``R_pi(s) = R(s, pi(s))``, so ``g_R[s, a] = g_Q[s, a] + lambda[s] * [a == pi(s)]``),
and ``A^T lambda = h`` is solved as ``lambda <- h + gamma * P_pi^T (m * lambda)``, a
gamma-contraction in the l1 norm (``P_pi^T`` has unit column sums). Products with
``P^T`` are scatter-adds over the successor lists (``.at[next_state].add``), never an
``S x S`` matrix. The same ``lambda`` gives the cotangents of ``mdp.prob`` and
``mdp.gamma``; ``next_state``, ``terminal`` and ``mdp.rewards`` (unused by the solver)
get none. The warm start does not change the fixed point: its cotangent is zero.

Limitations
-----------
- **Reverse mode only.** ``jax.jacfwd`` / ``jax.jvp`` (and so
  ``NUTS(..., forward_mode_differentiation=True)``) raise ``TypeError: can't apply forward-mode
  autodiff (jvp) to a custom_vjp function``. Use reverse mode (``jax.grad``,
  ``jax.jacrev``, NumPyro's default) or :func:`value_iteration_fixed_sweeps`.
- **Policy switches.** ``V*`` is piecewise smooth in ``R``: where two actions tie
  for the maximum the derivative jumps. There this module returns the one-sided
  derivative of the first maximising action (``jnp.argmax``), while autodiff through
  ``jnp.max`` (as in :func:`value_iteration_fixed_sweeps`) splits the cotangent among
  the tied actions; both are valid elements of the generalised gradient, and the set of
  such ``R`` has measure zero, so HMC is unaffected in practice.
- The gradient is that of the exact fixed point, evaluated at the converged iterate:
  it is only as accurate as the forward tolerance, and meaningless when
  ``converged`` is False. ``iterations``, ``residual`` and ``converged`` carry no
  gradient.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jax import lax

from bicrl.model.mdp import TabularMDP
from bicrl.model.planning import (
    DEFAULT_MAX_ITERATIONS,
    ValueIterationResult,
    bellman_sweep,
    convergence_threshold,
    default_tolerance,
    initial_values_of,
    transition_table,
    value_iteration,
)

__all__ = ["value_iteration_implicit", "value_iteration_fixed_sweeps"]


def value_iteration_implicit(
    mdp: TabularMDP,
    rewards,
    initial_values=None,
    tolerance: float | None = None,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
) -> ValueIterationResult:
    """:func:`~bicrl.model.planning.value_iteration` with implicit reverse-mode gradients.

    The forward values are exactly those of ``value_iteration`` (same arguments, same
    sweeps). ``jax.grad`` / ``jax.vjp`` of ``values`` and ``q_values`` w.r.t. ``rewards``
    (and ``mdp.prob``, ``mdp.gamma``) solve the adjoint system of the Bellman fixed point
    (see the module docstring) with a second ``while_loop`` to the same relative
    ``tolerance``. Jit- and vmap-able; reverse mode only (no ``jvp`` / ``jacfwd``).

    Parameters
    ----------
    mdp : TabularMDP
    rewards : Array, shape (S,) or (S, A)
        State rewards to plan with (typically :func:`~bicrl.model.planning.constrained_rewards`),
        or a reward per state and action (state-action constraints).
    initial_values : Array, shape (S,), optional
        Warm start; defaults to ``rewards`` (``max_a`` of a table). Gets a zero cotangent.
    tolerance : float, optional
        Relative sup-norm residual of the forward solve (and relative l1 residual of the
        adjoint solve); :func:`~bicrl.model.planning.default_tolerance` by default.
    max_iterations : int
        Sweeps after which either solve gives up.

    Returns
    -------
    ValueIterationResult
        ``values`` and ``q_values`` are differentiable; ``iterations``, ``residual`` and
        ``converged`` are not.
    """
    rewards = jnp.asarray(rewards)
    if tolerance is None:
        tolerance = default_tolerance(rewards.dtype)
    initial_values = (
        initial_values_of(rewards) if initial_values is None else jnp.asarray(initial_values, rewards.dtype)
    )
    # The layout is chosen here, where the transitions may still be concrete: inside the
    # custom_vjp they are traced, and only concrete ones get the merged successor lists.
    table = transition_table(mdp)
    values, q_values, iterations, residual, converged = _implicit_solve(
        tolerance, max_iterations, mdp, table, rewards, initial_values
    )
    return ValueIterationResult(values, q_values, iterations, lax.stop_gradient(residual), converged)


@partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _implicit_solve(tolerance, max_iterations, mdp, table, rewards, initial_values):
    return tuple(
        value_iteration(mdp, rewards, initial_values, tolerance=tolerance, max_iterations=max_iterations, table=table)
    )


def _implicit_solve_fwd(tolerance, max_iterations, mdp, table, rewards, initial_values):
    outputs = _implicit_solve(tolerance, max_iterations, mdp, table, rewards, initial_values)
    values, q_values = outputs[0], outputs[1]
    # The rewards ride along for their shape only: a table (S, A) gets a cotangent per entry.
    return outputs, (mdp, values, q_values, rewards)


def _implicit_solve_bwd(tolerance, max_iterations, residuals, cotangents):
    mdp, values, q_values, rewards = residuals
    # Cotangents of iterations / residual / converged are ignored: those outputs are not differentiable.
    g_values, g_q_values = cotangents[0], cotangents[1]
    dtype = values.dtype
    g_values = jnp.asarray(g_values, dtype)
    g_q_values = jnp.asarray(g_q_values, dtype)
    n_states = mdp.n_states
    non_terminal = (~mdp.terminal).astype(dtype)
    gamma = mdp.gamma.astype(dtype)

    # Greedy policy's successor lists, (S, K); first maximiser on ties, as jnp.argmax.
    policy = jnp.argmax(q_values, axis=-1)
    policy_next = jnp.take_along_axis(mdp.next_state, policy[:, None, None], axis=1)[:, 0]
    policy_prob = jnp.take_along_axis(mdp.prob, policy[:, None, None], axis=1)[:, 0].astype(dtype)

    def scatter_to_successors(next_state, weight):
        """``sum over entries of weight`` accumulated at ``next_state``: a product with P^T."""
        return jnp.zeros(n_states, dtype).at[next_state.ravel()].add(weight.ravel())

    # Cotangent reaching V through Q = R + gamma * m * (P V).
    weighted_q = (gamma * non_terminal)[:, None] * g_q_values
    through_q = scatter_to_successors(mdp.next_state, mdp.prob.astype(dtype) * weighted_q[..., None])
    h = g_values + through_q

    def adjoint_step(lam):
        return h + scatter_to_successors(policy_next, policy_prob * (gamma * non_terminal * lam)[:, None])

    def not_done(carry):
        lam, iteration, change = carry
        return (change > tolerance * (1.0 + jnp.sum(jnp.abs(lam)))) & (iteration < max_iterations)

    def body(carry):
        lam, iteration, _ = carry
        new_lam = adjoint_step(lam)
        return new_lam, iteration + 1, jnp.sum(jnp.abs(new_lam - lam))

    # The l1 norm: the adjoint map is a gamma-contraction in it (P_pi^T has unit column sums).
    first = adjoint_step(h)
    carry = (first, jnp.asarray(1, jnp.int32), jnp.sum(jnp.abs(first - h)))
    lam, _, _ = lax.while_loop(not_done, body, carry)

    # Q(s, a) holds R(s) (or R(s, a)) once, and V(s) = Q(s, pi(s)) holds it through lambda:
    # a state reward collects every action's cotangent, a table's entry its own (and lambda
    # on the greedy action's).
    greedy = jax.nn.one_hot(policy, mdp.n_actions, dtype=dtype)
    if rewards.ndim == 1:
        g_rewards = jnp.sum(g_q_values, axis=-1) + lam
    else:
        g_rewards = g_q_values + lam[:, None] * greedy

    # dT/dgamma and dT/dprob at fixed V, weighted by the cotangent of every (s, a) row:
    # g_Q itself plus lambda on the greedy action (V(s) = Q(s, pi(s)) on non-terminal states).
    row_weight = g_q_values + lam[:, None] * greedy
    row_weight = non_terminal[:, None] * row_weight
    next_values = values[mdp.next_state]
    g_prob = (gamma * row_weight)[..., None] * next_values
    g_gamma = jnp.sum(row_weight * jnp.sum(mdp.prob.astype(dtype) * next_values, axis=-1))
    g_mdp = TabularMDP(
        next_state=None,
        prob=g_prob.astype(mdp.prob.dtype),
        rewards=None,
        terminal=None,
        gamma=g_gamma.astype(mdp.gamma.dtype),
    )
    # The table is a layout of mdp's transitions: their cotangent is all in g_mdp.
    return g_mdp, None, g_rewards, None


_implicit_solve.defvjp(_implicit_solve_fwd, _implicit_solve_bwd)


def value_iteration_fixed_sweeps(mdp: TabularMDP, rewards, n_sweeps: int, initial_values=None) -> ValueIterationResult:
    """Exactly ``n_sweeps`` Bellman sweeps in a ``lax.scan``, differentiable by plain autodiff.

    A reference for :func:`value_iteration_implicit` (forward and reverse mode both work);
    the error of ``V`` after ``n`` sweeps is ``O(gamma^n)``. Autodiff through ``jnp.max``
    splits the cotangent among tied actions.

    Parameters
    ----------
    mdp : TabularMDP
    rewards : Array, shape (S,) or (S, A)
    n_sweeps : int
        Number of sweeps, >= 1 (static).
    initial_values : Array, shape (S,), optional
        Starting ``V``; defaults to ``rewards`` (``max_a`` of a table).

    Returns
    -------
    ValueIterationResult
        ``q_values`` from the value function before the last sweep, as in
        :func:`~bicrl.model.planning.value_iteration`; ``converged`` judges the last
        residual against :func:`~bicrl.model.planning.default_tolerance`.

    Raises
    ------
    ValueError
        If ``n_sweeps`` is not a positive integer.
    """
    if isinstance(n_sweeps, bool) or not isinstance(n_sweeps, int) or n_sweeps < 1:
        raise ValueError(f"n_sweeps must be a positive integer, got {n_sweeps!r}")
    rewards = jnp.asarray(rewards)
    values = initial_values_of(rewards) if initial_values is None else jnp.asarray(initial_values, rewards.dtype)

    def sweep(carry, _):
        values, _, _ = carry
        new_values, q_values = bellman_sweep(mdp, rewards, values)
        return (new_values, q_values, jnp.max(jnp.abs(new_values - values))), None

    q_init = jnp.zeros((mdp.n_states, mdp.n_actions), rewards.dtype)
    carry = (values, q_init, jnp.zeros((), rewards.dtype))
    (values, q_values, residual), _ = lax.scan(sweep, carry, None, length=n_sweeps)
    residual = lax.stop_gradient(residual)
    converged = residual <= convergence_threshold(lax.stop_gradient(values), default_tolerance(rewards.dtype))
    return ValueIterationResult(values, q_values, jnp.asarray(n_sweeps, jnp.int32), residual, converged)
