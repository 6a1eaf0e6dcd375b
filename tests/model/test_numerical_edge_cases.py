"""Numerical edge cases of the planner, the likelihood and the Grid-Walk acceptance step.

Extremes of the paper's parameters (beta from 1e-3 to 1e3, penalties down to -1e4, gamma up
to 0.999), degenerate data (a demonstration at a terminal state, a constraint on the goal,
states no demonstration can reach) and a solver that runs out of sweeps. Values are checked
against closed forms: ``V`` by policy evaluation, a linear solve in float64, and the
Boltzmann log-likelihood computed from that ``V`` in NumPy.
"""

from __future__ import annotations

import functools
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpyro.infer.util import log_density

from bicrl.analysis.exact import exact_posterior
from bicrl.model import (
    bicrl_model,
    constrained_rewards,
    dense_transitions,
    gridworld,
    make_demonstrations,
    mdp_from_dense,
    paper_constraint_prior,
    value_iteration,
)
from bicrl.model.bicrl_model import constraint_log_likelihood
from bicrl.samplers import GridWalk

BETAS = (1e-3, 1.0, 1e3)
PENALTIES = (-1e-3, -10.0, -1e4)
GAMMAS = (0.5, 0.95, 0.999)
# A 3 x 3 grid, goal top-left; the demonstrations include moves away from the goal, so that
# with a large beta each pair's log-probability is a large negative number, not 0.
PAIRS = ([8, 5, 4, 7, 8, 2], [0, 2, 0, 3, 2, 1])


def _grid(gamma, slip=0.1):
    return gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], slip=slip, gamma=gamma)


def _demonstrations(states=PAIRS[0], actions=PAIRS[1], n_states=9, n_actions=4):
    return make_demonstrations(states, actions, None, n_states=n_states, n_actions=n_actions)


def _closed_form_values(mdp, rewards, policy):
    """``V^pi`` by a linear solve (float64): ``(I - gamma m P_pi) V = R``, ``m`` = 1 - terminal."""
    dense = dense_transitions(mdp)
    n_states = dense.shape[0]
    transition = dense[np.arange(n_states), policy]
    transition[np.asarray(mdp.terminal)] = 0.0
    return np.linalg.solve(np.eye(n_states) - float(mdp.gamma) * transition, np.asarray(rewards, np.float64))


def _closed_form_q(mdp, rewards, values):
    dense = dense_transitions(mdp)
    future = float(mdp.gamma) * dense @ values
    future[np.asarray(mdp.terminal)] = 0.0
    return np.asarray(rewards, np.float64)[:, None] + future


def _optimal_values(mdp, rewards):
    """``V*`` by policy iteration in float64 (exact up to the linear solves)."""
    policy = np.zeros(mdp.n_states, dtype=np.int64)
    for _ in range(100):
        values = _closed_form_values(mdp, rewards, policy)
        q_values = _closed_form_q(mdp, rewards, values)
        improved = np.where(
            q_values.max(axis=1) > q_values[np.arange(mdp.n_states), policy] + 1e-12, q_values.argmax(axis=1), policy
        )
        if np.array_equal(improved, policy):
            return values, q_values
        policy = improved
    raise AssertionError("policy iteration did not stop")


def _reference_log_likelihood(q_values, states, actions, beta):
    """``sum_i log softmax(beta Q(s_i, .))[a_i]`` in float64 NumPy, shifted by the row maximum."""
    logits = beta * (q_values - q_values.max(axis=1, keepdims=True))
    log_policy = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
    return float(log_policy[np.asarray(states), np.asarray(actions)].sum())


@functools.partial(jax.jit, static_argnames=("max_iterations",))
def _log_likelihood(mdp, demonstrations, constraints, penalty, beta, max_iterations=20_000):
    log_likelihood, solution = constraint_log_likelihood(
        mdp, demonstrations, constraints, penalty, beta, max_iterations=max_iterations
    )
    return log_likelihood, solution


@pytest.fixture
def float32():
    """JAX's default precision, even if another test module switched x64 on globally."""
    with jax.enable_x64(False):
        yield


CONSTRAINTS = np.zeros(9, np.int32)
CONSTRAINTS[[1, 4]] = 1  # beside the goal and the centre: on the way of every demonstration


@pytest.mark.parametrize("gamma", GAMMAS)
def test_log_likelihood_stays_finite_at_extreme_settings_float32(gamma, float32):
    environment = _grid(gamma)
    assert environment.mdp.rewards.dtype == jnp.float32
    demonstrations = _demonstrations()
    n_pairs = len(PAIRS[0])
    for beta, penalty in itertools.product(BETAS, PENALTIES):
        log_likelihood, solution = _log_likelihood(
            environment.mdp, demonstrations, jnp.asarray(CONSTRAINTS), jnp.float32(penalty), jnp.float32(beta)
        )
        assert bool(solution.converged), (beta, penalty, gamma)
        assert np.isfinite(float(log_likelihood)), (beta, penalty, gamma, float(log_likelihood))
        assert float(log_likelihood) <= 0.0
        # Accurate to what float32 and the solver's stopping rule allow (not more: at beta 1e3,
        # gamma 0.999 and penalty -1e4 that is thousands of nats; use float64 there).
        rewards = np.where(CONSTRAINTS.astype(bool), penalty, np.asarray(environment.mdp.rewards, np.float64))
        values, q_values = _optimal_values(environment.mdp, rewards)
        expected = _reference_log_likelihood(q_values, *PAIRS, beta)
        # Stopping error plus float32 rounding of every sweep (eps * max |V|, contracted by 1 - gamma).
        rounding = 8 * np.finfo(np.float32).eps * (1.0 + np.max(np.abs(values))) / (1 - gamma)
        value_error = gamma / (1 - gamma) * float(solution.residual) + rounding
        tolerance = 2 * beta * n_pairs * 2 * value_error + 1e-5 * abs(expected) + 1e-5
        error = abs(float(log_likelihood) - expected)
        assert error <= tolerance, (beta, penalty, gamma, float(log_likelihood), expected)


@pytest.mark.parametrize("gamma", GAMMAS)
def test_log_likelihood_matches_the_closed_form_at_extreme_settings(float64, gamma):
    environment = _grid(gamma)
    mdp = environment.mdp
    demonstrations = _demonstrations()
    for beta, penalty in itertools.product(BETAS, PENALTIES):
        rewards = constrained_rewards(mdp.rewards, jnp.asarray(CONSTRAINTS), jnp.asarray(penalty))
        values, q_values = _optimal_values(mdp, rewards)
        expected = _reference_log_likelihood(q_values, *PAIRS, beta)
        log_likelihood, solution = _log_likelihood(
            mdp, demonstrations, jnp.asarray(CONSTRAINTS), jnp.asarray(penalty), jnp.asarray(beta)
        )
        assert bool(solution.converged)
        # VI stops at a relative residual of 1e-10: |V - V*| <= gamma / (1 - gamma) * residual.
        value_error = gamma / (1 - gamma) * float(solution.residual)
        np.testing.assert_allclose(np.asarray(solution.values), values, rtol=0, atol=value_error + 1e-9)
        # The log-likelihood moves by at most 2 beta |dQ| per pair, with |dQ| <= (1 + gamma) * value error.
        tolerance = 2 * beta * len(PAIRS[0]) * (2 * value_error + 1e-9) + 1e-9 * abs(expected)
        assert abs(float(log_likelihood) - expected) <= tolerance, (beta, penalty, float(log_likelihood), expected)


def test_float32_and_float64_log_likelihoods_agree_at_moderate_settings(float32):
    # Where float32 has the digits for it (|beta * Q| ~ 1e3), it agrees with the closed form to ~1e-4.
    environment = _grid(0.95)
    demonstrations = _demonstrations()
    for beta, penalty in itertools.product((1e-3, 1.0, 10.0), (-1e-3, -10.0, -100.0)):
        rewards64 = np.where(CONSTRAINTS.astype(bool), penalty, np.asarray(environment.mdp.rewards, np.float64))
        _, q_values = _optimal_values(environment.mdp, rewards64)
        expected = _reference_log_likelihood(q_values, *PAIRS, beta)
        log_likelihood, _ = _log_likelihood(
            environment.mdp, demonstrations, jnp.asarray(CONSTRAINTS), jnp.float32(penalty), jnp.float32(beta)
        )
        assert float(log_likelihood) == pytest.approx(expected, rel=1e-4, abs=1e-4 * (1 + beta * abs(penalty)))


def test_huge_beta_times_q_is_not_broken_by_fused_multiply_add(float32):
    # |beta * Q| ~ 1e10 in float32: jit used to give NaN or inf (fma(beta, Q, -max) kept the product's
    # rounding error as the best action's logit); now it is the sum of each pair's gap times beta.
    q_values = jnp.array([[-0.43, -1.37, 0.62, -1.48], [2.0, 2.0, 2.0, 2.0]], jnp.float32) * 1e3
    demonstrations = make_demonstrations([0, 0, 1], [2, 0, 3], None, n_states=2, n_actions=4)
    from bicrl.model import boltzmann_log_likelihood

    for beta in (1e3, 1e7, 1e10):
        eager = float(boltzmann_log_likelihood(q_values, demonstrations, beta))
        jitted = float(jax.jit(boltzmann_log_likelihood)(q_values, demonstrations, beta))
        gap = float(q_values[0, 0] - q_values[0, 2])
        expected = beta * gap - math.log(4.0)  # pair 1 is optimal (log-prob ~0), pair 3 at a tie
        assert eager == jitted
        assert eager == pytest.approx(expected, rel=1e-6)


def test_demonstration_at_a_terminal_state_contributes_minus_log_a(float64):
    environment = _grid(0.95)
    mdp = environment.mdp
    constraints = jnp.asarray(CONSTRAINTS)
    without = _demonstrations()
    with_terminal = _demonstrations(PAIRS[0] + [0, 0], PAIRS[1] + [1, 3])
    for beta in BETAS:
        first, _ = _log_likelihood(mdp, without, constraints, jnp.asarray(-10.0), jnp.asarray(beta))
        second, _ = _log_likelihood(mdp, with_terminal, constraints, jnp.asarray(-10.0), jnp.asarray(beta))
        # Every action of a terminal state has Q = R: uniform, log 1/4 per pair, for any beta.
        assert float(second - first) == pytest.approx(-2 * math.log(4.0), abs=1e-12)


@pytest.mark.parametrize("gamma", GAMMAS)
def test_constraint_on_the_goal(float64, gamma):
    environment = _grid(gamma)
    mdp = environment.mdp
    constraints = np.zeros(9, np.int32)
    constraints[0] = 1
    for penalty in PENALTIES:
        rewards = constrained_rewards(mdp.rewards, jnp.asarray(constraints), jnp.asarray(penalty))
        solution = value_iteration(mdp, rewards)
        assert bool(solution.converged)
        values, _ = _optimal_values(mdp, rewards)
        value_error = gamma / (1 - gamma) * float(solution.residual)
        np.testing.assert_allclose(np.asarray(solution.values), values, rtol=0, atol=value_error + 1e-9)
        assert float(solution.values[0]) == penalty  # V(goal) = R'(goal): the penalty replaces the reward
        log_likelihood, _ = _log_likelihood(
            mdp, _demonstrations(), jnp.asarray(constraints), jnp.asarray(penalty), jnp.asarray(1.0)
        )
        assert np.isfinite(float(log_likelihood))
    # A goal worse than wandering for ever is avoided (no move slips into it from a neighbour that
    # heads away): V is -1 / (1 - gamma) everywhere else, to the solver's relative tolerance, which is
    # relative to max |V| = 1e4 (the goal's).
    solution = value_iteration(mdp, constrained_rewards(mdp.rewards, jnp.asarray(constraints), jnp.asarray(-1e4)))
    value_error = gamma / (1 - gamma) * float(solution.residual)
    assert value_error <= 1e-10 * (1 + 1e4) * gamma / (1 - gamma)
    np.testing.assert_allclose(np.asarray(solution.values[1:]), -1 / (1 - gamma), rtol=0, atol=value_error + 1e-12)


def _unreachable_mdp(gamma):
    """Five states: 0 -> 1 -> 2 (goal) on a line; 3 and 4 are a separate loop nobody reaches.

    Actions: 0 forward, 1 stay. State 3 moves to 4 and 4 to 3 whatever the action: the goal is
    unreachable from them, so their values are -1 / (1 - gamma): the slowest case of value
    iteration (a full gamma-contraction from a cold start).
    """
    transitions = np.zeros((5, 2, 5))
    transitions[0, 0, 1] = transitions[1, 0, 2] = 1.0
    transitions[0, 1, 0] = transitions[1, 1, 1] = 1.0
    transitions[2, :, 2] = 1.0
    transitions[3, :, 4] = transitions[4, :, 3] = 1.0
    return mdp_from_dense(transitions, [-1.0, -1.0, 5.0, -1.0, -1.0], [2], gamma)


@pytest.mark.parametrize("gamma", GAMMAS)
def test_unreachable_states_converge_to_the_closed_form(float64, gamma):
    mdp = _unreachable_mdp(gamma)
    for penalty in PENALTIES:
        constraints = jnp.asarray([0, 0, 0, 1, 0])
        rewards = constrained_rewards(mdp.rewards, constraints, jnp.asarray(penalty))
        solution = value_iteration(mdp, rewards)
        assert bool(solution.converged), (gamma, penalty, int(solution.iterations))
        values, _ = _optimal_values(mdp, rewards)
        value_error = gamma / (1 - gamma) * float(solution.residual)
        np.testing.assert_allclose(np.asarray(solution.values), values, rtol=0, atol=value_error + 1e-9)


def test_unreachable_states_keep_their_prior(float64):
    # The demonstrations never reach states 3 and 4, and no Q of a demonstrated state depends on
    # them: under independent bits their posterior marginals are the prior's 0.5, exactly.
    import numpyro.distributions as dist

    mdp = _unreachable_mdp(0.9)
    demonstrations = make_demonstrations([0, 1, 0], [0, 0, 0], None, n_states=5, n_actions=2)
    exact = exact_posterior(
        mdp,
        demonstrations,
        beta=2.0,
        penalty_prior=dist.Uniform(-10.0, 0.0),
        constraint_prior=paper_constraint_prior(),
    )
    np.testing.assert_allclose(exact.constraint_marginals[3:], 0.5, atol=1e-9)
    assert np.all(np.isfinite(exact.constraint_marginals)) and np.isfinite(exact.penalty_mean)


def test_value_iteration_reports_non_convergence_instead_of_a_wrong_answer(float64):
    mdp = _unreachable_mdp(0.999)
    rewards = mdp.rewards
    exact, _ = _optimal_values(mdp, rewards)
    for max_iterations in (1, 10, 1000):
        solution = value_iteration(mdp, rewards, max_iterations=max_iterations)
        assert not bool(solution.converged)
        assert int(solution.iterations) == max_iterations
        # Those values are wrong (states 3 and 4 are far from -1000), and the flag says so.
        assert np.max(np.abs(np.asarray(solution.values) - exact)) > 1.0
    solution = value_iteration(mdp, rewards)
    assert bool(solution.converged)
    np.testing.assert_allclose(np.asarray(solution.values), exact, rtol=1e-6)


def test_unconverged_value_iteration_gives_a_nan_log_likelihood(float32):
    environment = _grid(0.999)
    demonstrations = _demonstrations()
    constraints = np.zeros(9, np.int32)
    constraints[0] = 1  # the goal: values must contract all the way to -1 / (1 - gamma)
    log_likelihood, solution = _log_likelihood(
        environment.mdp,
        demonstrations,
        jnp.asarray(constraints),
        jnp.float32(-1e4),
        jnp.float32(1.0),
        max_iterations=50,
    )
    assert not bool(solution.converged)
    assert np.isnan(float(log_likelihood))  # so that no sampler trusts the unconverged Q


# A long compile-bound case: in the slow run, which CI runs too (benchmarks/README.md, "Wall time of the test suite").
@pytest.mark.slow
def test_gridwalk_rejects_every_proposal_whose_value_iteration_did_not_converge(float32):
    """One Grid-Walk step at a time, with a solver allowed a single sweep.

    The state comes from a converged solve. With ``max_iterations=1`` a proposal converges
    only when the warm start is already its fixed point (a penalty move while no bit is
    on, say); any other proposal's log joint is NaN and must be rejected.
    """
    environment = _grid(0.95)
    demonstrations = _demonstrations()
    args = (environment.mdp, demonstrations)
    kernel = GridWalk(flip_ratio=1.0, step_size=2.0)
    independent_bits = {"constraint_prior": paper_constraint_prior()}  # no shared probability to carry
    start = {"constraints": jnp.zeros(9, jnp.int32), "penalty": -5.0}
    state = kernel.init(jax.random.key(0), 0, start, args, independent_bits)
    one_sweep = {"max_iterations": 1, **independent_bits}
    step = jax.jit(lambda state: kernel.sample(state, args, one_sweep))

    def proposal_log_joint(z, warm_start):
        kwargs = {**one_sweep, "warm_start": warm_start}
        return log_density(bicrl_model, args, kwargs, z)[0]

    proposal_log_joint = jax.jit(proposal_log_joint)
    n_nan = n_finite_accepted = 0
    for index in range(60):
        state = state._replace(rng_key=jax.random.key(index + 1))
        new_state = step(state)
        proposal = _proposal(kernel, state)
        log_joint = float(proposal_log_joint(proposal, state.value_function))
        accepted = not all(np.array_equal(np.asarray(new_state.z[k]), np.asarray(state.z[k])) for k in state.z)
        if math.isnan(log_joint):
            n_nan += 1
            assert not accepted and float(new_state.accept_prob) == 0.0
            assert float(new_state.potential_energy) == float(state.potential_energy)
        else:
            n_finite_accepted += accepted
        assert np.isfinite(float(new_state.potential_energy))
        state = new_state
    assert n_nan >= 10  # the crafted case did exercise the NaN branch
    assert n_finite_accepted >= 1  # and the kernel still moves where it converges


def _proposal(kernel, state):
    """The proposal GridWalk makes from ``state`` (the kernel's key splitting, see test_grid_walk.py)."""
    _, key_move, key_site, key_noise, _, _ = jax.random.split(state.rng_key, 6)
    constraints = state.z["constraints"]
    is_flip = jax.random.uniform(key_move) < kernel.flip_ratio / (kernel.flip_ratio + 1.0)
    site = jax.random.randint(key_site, (), 0, constraints.shape[0])
    if bool(is_flip):
        return {**state.z, "constraints": constraints.at[site].set(1 - constraints[site])}
    noise = jax.random.normal(key_noise, dtype=state.z["penalty"].dtype)
    return {**state.z, "penalty": state.z["penalty"] + kernel.step_size * noise}


# A long compile-bound case: in the slow run, which CI runs too (benchmarks/README.md, "Wall time of the test suite").
@pytest.mark.slow
def test_gridwalk_chain_at_extreme_settings_has_finite_draws(float32):
    # beta 1e3, gamma 0.999 and a prior reaching -1e4, float32: every draw and log joint finite.
    import numpyro.distributions as dist

    from bicrl.model import make_problem
    from bicrl.samplers.run import run_grid_walk
    from bicrl.samplers.run_settings import make_run_settings

    environment = _grid(0.999)
    mcmc = run_grid_walk(
        make_problem(environment.mdp, _demonstrations(), beta=1e3, penalty_prior=dist.Uniform(-1e4, 0.0)),
        make_run_settings(num_samples=300, seed=3),
        step_size=500.0,
        flip_ratio=2.0,
    )
    samples = mcmc.get_samples()
    assert np.all(np.isfinite(np.asarray(samples["penalty"])))
    assert np.all(np.isfinite(np.asarray(mcmc.get_extra_fields()["potential_energy"])))
    assert int(mcmc.last_state.stats.flip_accepts) + int(mcmc.last_state.stats.penalty_accepts) > 0
