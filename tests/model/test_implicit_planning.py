"""Tests of the implicitly differentiated planner (bicrl.model.implicit_planning).

Reverse mode only: nothing here uses jvp / jacfwd, which a custom_vjp does not support.
"""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import pytest
from numpyro.infer import MCMC, NUTS, DiscreteHMCGibbs
from numpyro.infer.util import potential_energy

from bicrl.model.demonstrations import simulate_boltzmann_demonstrations
from bicrl.model.gridworld import gridworld
from bicrl.model.implicit_planning import value_iteration_fixed_sweeps, value_iteration_implicit
from bicrl.model.likelihood import boltzmann_log_likelihood
from bicrl.model.mdp import dense_transitions
from bicrl.model.planning import constrained_rewards, value_iteration


@pytest.fixture(scope="module", autouse=True)
def _float64_for_this_module():
    """Finite differences at 1e-4 need float64; scoped to this module (not set globally at import)."""
    with jax.enable_x64(True):
        yield


BETA = 1.0
TRUE_PENALTY = -5.0
# Penalties away from policy switches (the greedy action is unique with a margin there).
SMOOTH_PENALTIES = (-12.0, -5.0, -0.3)
# Penalty equal to the living reward: the constraints vanish and the grid is symmetric, so
# state (1, 1) ties between "up" and "left" exactly.
TIE_PENALTY = -1.0
FD_STEP = 1e-4
FD_TOLERANCE = 1e-13  # forward-solve tolerance for finite differences, so that solver error << step^2
# sweeps for the scan reference: gamma^n * |V| ~ 0.9^600 * 10 ~ 1e-26
N_SWEEPS = 600


@pytest.fixture(scope="module")
def environment():
    return gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9)


@pytest.fixture(scope="module")
def mdp(environment):
    return environment.mdp


@pytest.fixture(scope="module")
def constraints():
    # Cells (0, 1) and (1, 1): asymmetric, so that the greedy policy has no ties.
    return jnp.zeros(9, jnp.int32).at[jnp.array([1, 4])].set(1)


@pytest.fixture(scope="module")
def rng_key():
    return jax.random.PRNGKey(20240531)


@pytest.fixture(scope="module")
def demonstrations(rng_key, environment, constraints):
    return simulate_boltzmann_demonstrations(
        rng_key, environment.mdp, constraints, TRUE_PENALTY, BETA, 10, environment.start_states
    )


def _implicit(mdp, rewards):
    return value_iteration_implicit(mdp, rewards)


def _implicit_tight(mdp, rewards):
    return value_iteration_implicit(mdp, rewards, tolerance=FD_TOLERANCE)


def _sweeps(mdp, rewards):
    return value_iteration_fixed_sweeps(mdp, rewards, N_SWEEPS)


# Module-level jitted functions with the solver static, so that each compiles once per module.
def _reward_log_likelihood(rewards, mdp, demonstrations, solver):
    return boltzmann_log_likelihood(solver(mdp, rewards).q_values, demonstrations, BETA)


def _penalty_log_likelihood(penalty, mdp, constraints, demonstrations, solver):
    rewards = constrained_rewards(mdp.rewards, constraints, penalty)
    return _reward_log_likelihood(rewards, mdp, demonstrations, solver)


reward_log_likelihood = jax.jit(_reward_log_likelihood, static_argnames="solver")
penalty_log_likelihood = jax.jit(_penalty_log_likelihood, static_argnames="solver")
reward_gradient = jax.jit(jax.grad(_reward_log_likelihood), static_argnames="solver")
penalty_gradient = jax.jit(jax.grad(_penalty_log_likelihood), static_argnames="solver")


@jax.jit
def implicit_jacobians(mdp, rewards):
    """(dV/dR, dQ/dR) by reverse mode through value_iteration_implicit."""
    return jax.jacrev(lambda r: value_iteration_implicit(mdp, r)[:2])(rewards)


def _greedy_margin(mdp, rewards):
    """Smallest gap between the best and second-best action over non-terminal states."""
    q_sorted = np.sort(np.asarray(value_iteration(mdp, rewards).q_values), axis=-1)
    return np.min((q_sorted[:, -1] - q_sorted[:, -2])[~np.asarray(mdp.terminal)])


def _central_difference(function, x, step=FD_STEP):
    """Central differences of a scalar function of an array (or of a scalar)."""
    x = np.asarray(x, dtype=np.float64)
    flat = x.ravel()
    gradient = np.zeros_like(flat)
    for i in range(flat.size):
        offset = np.zeros_like(flat)
        offset[i] = step
        up = float(function(jnp.asarray((flat + offset).reshape(x.shape))))
        down = float(function(jnp.asarray((flat - offset).reshape(x.shape))))
        gradient[i] = (up - down) / (2 * step)
    return gradient.reshape(x.shape)


def _closed_form_jacobians(mdp, rewards):
    """dV/dR = (I - gamma diag(m) P_pi)^{-1} and dQ/dR = I + gamma diag(m) P dV/dR, by a dense solve."""
    q_values = np.asarray(value_iteration(mdp, rewards).q_values)
    policy = np.argmax(q_values, axis=-1)
    dense = dense_transitions(mdp)
    n_states = mdp.n_states
    non_terminal = ~np.asarray(mdp.terminal)
    gamma = float(mdp.gamma)
    policy_transitions = dense[np.arange(n_states), policy] * non_terminal[:, None]
    value_jacobian = np.linalg.solve(np.eye(n_states) - gamma * policy_transitions, np.eye(n_states))
    q_jacobian = np.eye(n_states)[:, None, :] + gamma * non_terminal[:, None, None] * np.einsum(
        "sat,tr->sar", dense, value_jacobian
    )
    return value_jacobian, q_jacobian


# --- forward computation ---------------------------------------------------------------


@pytest.mark.parametrize("warm", [False, True])
def test_forward_equals_value_iteration(mdp, constraints, warm):
    rewards = constrained_rewards(mdp.rewards, constraints, jnp.asarray(-3.0))
    initial_values = jnp.linspace(-2.0, 1.0, mdp.n_states) if warm else None
    expected = value_iteration(mdp, rewards, initial_values)
    for solver in (value_iteration_implicit, jax.jit(value_iteration_implicit)):
        result = solver(mdp, rewards, initial_values)
        # The same sweeps; under custom_vjp the transitions are traced, so the planner sums
        # each action's successors instead of the shared lists (a different rounding order).
        for field in ("values", "q_values", "residual"):
            np.testing.assert_allclose(getattr(result, field), getattr(expected, field), rtol=1e-13, atol=1e-13)
        for field in ("iterations", "converged"):
            np.testing.assert_array_equal(getattr(result, field), getattr(expected, field), err_msg=field)
    assert bool(expected.converged)


def test_fixed_sweeps_reach_the_fixed_point(mdp, constraints):
    rewards = constrained_rewards(mdp.rewards, constraints, jnp.asarray(-3.0))
    expected = value_iteration(mdp, rewards)
    result = value_iteration_fixed_sweeps(mdp, rewards, N_SWEEPS)
    np.testing.assert_allclose(result.values, expected.values, rtol=0, atol=1e-8)
    np.testing.assert_allclose(result.q_values, expected.q_values, rtol=0, atol=1e-8)
    assert bool(result.converged) and int(result.iterations) == N_SWEEPS


@pytest.mark.parametrize("n_sweeps", [0, -1, 2.5, True])
def test_fixed_sweeps_rejects_bad_sweep_count(mdp, n_sweeps):
    with pytest.raises(ValueError, match="n_sweeps"):
        value_iteration_fixed_sweeps(mdp, mdp.rewards, n_sweeps)


# --- gradients -------------------------------------------------------------------------


@pytest.mark.parametrize("penalty", SMOOTH_PENALTIES)
def test_penalty_gradient_matches_finite_differences_and_sweeps(mdp, constraints, demonstrations, penalty):
    penalty = jnp.asarray(penalty)
    assert _greedy_margin(mdp, constrained_rewards(mdp.rewards, constraints, penalty)) > 1e-3
    data = (mdp, constraints, demonstrations)
    gradient = float(penalty_gradient(penalty, *data, solver=_implicit))
    finite_difference = _central_difference(lambda p: penalty_log_likelihood(p, *data, solver=_implicit_tight), penalty)
    through_sweeps = float(penalty_gradient(penalty, *data, solver=_sweeps))
    scale = 1.0 + abs(gradient)
    assert abs(gradient - float(finite_difference)) < 1e-6 * scale
    assert abs(gradient - through_sweeps) < 1e-8 * scale


@pytest.mark.parametrize("penalty", SMOOTH_PENALTIES)
def test_reward_gradient_matches_finite_differences_and_sweeps(mdp, constraints, demonstrations, penalty):
    rewards = constrained_rewards(mdp.rewards, constraints, jnp.asarray(penalty))
    data = (mdp, demonstrations)
    gradient = np.asarray(reward_gradient(rewards, *data, solver=_implicit))
    finite_difference = _central_difference(lambda r: reward_log_likelihood(r, *data, solver=_implicit_tight), rewards)
    through_sweeps = reward_gradient(rewards, *data, solver=_sweeps)
    scale = 1.0 + np.max(np.abs(gradient))
    np.testing.assert_allclose(gradient, finite_difference, rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(gradient, through_sweeps, rtol=0, atol=1e-8 * scale)


def test_transition_and_discount_gradients_match_sweeps(mdp, constraints, demonstrations):
    rewards = constrained_rewards(mdp.rewards, constraints, jnp.asarray(TRUE_PENALTY))

    @partial(jax.jit, static_argnames="solver")
    @partial(jax.grad, argnums=(0, 1))
    def gradients(prob, gamma, solver):
        perturbed = mdp._replace(prob=prob, gamma=gamma)
        return boltzmann_log_likelihood(solver(perturbed, rewards).q_values, demonstrations, BETA)

    implicit = gradients(mdp.prob, mdp.gamma, solver=_implicit)
    reference = gradients(mdp.prob, mdp.gamma, solver=_sweeps)
    np.testing.assert_allclose(implicit[0], reference[0], rtol=0, atol=1e-7)
    np.testing.assert_allclose(implicit[1], reference[1], rtol=1e-8)
    assert np.max(np.abs(implicit[0])) > 0


@pytest.mark.parametrize("penalty", SMOOTH_PENALTIES)
def test_value_jacobian_matches_dense_solve(mdp, constraints, penalty):
    rewards = constrained_rewards(mdp.rewards, constraints, jnp.asarray(penalty))
    value_jacobian, q_jacobian = _closed_form_jacobians(mdp, rewards)
    implicit_values, implicit_q = implicit_jacobians(mdp, rewards)
    np.testing.assert_allclose(implicit_values, value_jacobian, rtol=0, atol=1e-8)
    np.testing.assert_allclose(implicit_q, q_jacobian, rtol=0, atol=1e-8)


def test_warm_start_gets_zero_cotangent(mdp, constraints, demonstrations):
    rewards = constrained_rewards(mdp.rewards, constraints, jnp.asarray(TRUE_PENALTY))

    @jax.jit
    @partial(jax.grad, argnums=(0, 1))
    def gradients(rewards, initial_values):
        result = value_iteration_implicit(mdp, rewards, initial_values)
        return boltzmann_log_likelihood(result.q_values, demonstrations, BETA) + jnp.sum(result.values)

    g_rewards, g_initial = gradients(rewards, jnp.zeros_like(rewards))
    g_rewards_cold, _ = gradients(rewards, rewards)
    np.testing.assert_array_equal(g_initial, 0.0)
    np.testing.assert_allclose(g_rewards, g_rewards_cold, rtol=0, atol=1e-8)


def test_tie_gives_a_one_sided_derivative(mdp, constraints, demonstrations):
    """At a policy switch the gradient is the derivative of one side (the first maximiser)."""
    penalty = jnp.asarray(TIE_PENALTY)
    assert _greedy_margin(mdp, constrained_rewards(mdp.rewards, constraints, penalty)) < 1e-12
    data = (mdp, constraints, demonstrations)
    gradient = float(penalty_gradient(penalty, *data, solver=_implicit))
    step = 1e-6
    at_tie, below, above = (
        float(penalty_log_likelihood(penalty + offset, *data, solver=_implicit_tight)) for offset in (0.0, -step, step)
    )
    left, right = (at_tie - below) / step, (above - at_tie) / step
    assert abs(left - right) > 1.0  # a genuine kink
    assert min(abs(gradient - left), abs(gradient - right)) < 1e-3 * (1.0 + abs(gradient))


def test_gradient_under_jit_and_vmap(mdp, constraints, demonstrations):
    data = (mdp, constraints, demonstrations)
    penalties = jnp.asarray(SMOOTH_PENALTIES)
    one_by_one = np.array([float(penalty_gradient(p, *data, solver=_implicit)) for p in penalties])
    batched = jax.jit(jax.vmap(penalty_gradient, in_axes=(0, None, None, None, None)), static_argnums=4)
    np.testing.assert_allclose(batched(penalties, *data, _implicit), one_by_one, rtol=1e-9)
    # vmap over whole reward vectors, through jacrev of values and Q.
    rewards = jax.vmap(lambda p: constrained_rewards(mdp.rewards, constraints, p))(penalties)
    value_jacobians, q_jacobians = jax.jit(jax.vmap(implicit_jacobians, in_axes=(None, 0)))(mdp, rewards)
    for i, penalty in enumerate(SMOOTH_PENALTIES):
        expected_values, expected_q = _closed_form_jacobians(mdp, rewards[i])
        np.testing.assert_allclose(value_jacobians[i], expected_values, rtol=0, atol=1e-8, err_msg=f"{penalty}")
        np.testing.assert_allclose(q_jacobians[i], expected_q, rtol=0, atol=1e-8, err_msg=f"{penalty}")


# --- NumPyro ---------------------------------------------------------------------------


def _penalty_model(mdp, constraints, demonstrations):
    penalty = numpyro.sample("penalty", dist.Uniform(-20.0, 0.0))
    solution = value_iteration_implicit(mdp, constrained_rewards(mdp.rewards, constraints, penalty))
    log_likelihood = boltzmann_log_likelihood(solution.q_values, demonstrations, BETA)
    numpyro.factor("log_likelihood", jnp.where(solution.converged, log_likelihood, jnp.nan))


def test_potential_energy_is_differentiable(mdp, constraints, demonstrations):
    model_args = (mdp, constraints, demonstrations)

    def energy(unconstrained_penalty):
        return potential_energy(_penalty_model, model_args, {}, {"penalty": unconstrained_penalty})

    unconstrained = jnp.asarray(0.3)
    gradient = jax.jit(jax.grad(energy))(unconstrained)
    assert np.isfinite(float(gradient))
    finite_difference = _central_difference(jax.jit(energy), unconstrained, step=1e-5)
    np.testing.assert_allclose(gradient, finite_difference, rtol=1e-5)


# A long compile-bound case: in the slow run, which CI runs too (benchmarks/README.md, "Wall time of the test suite").
@pytest.mark.slow
def test_nuts_runs_on_the_penalty(mdp, constraints, demonstrations, rng_key):
    mcmc = MCMC(NUTS(_penalty_model), num_warmup=200, num_samples=200, progress_bar=False)
    mcmc.run(rng_key, mdp, constraints, demonstrations)
    penalty = np.asarray(mcmc.get_samples()["penalty"])
    assert penalty.shape == (200,)
    assert np.isfinite(penalty.mean()) and -20.0 < penalty.mean() < 0.0
    assert not np.any(np.asarray(mcmc.get_extra_fields()["diverging"]))


@pytest.mark.slow
def test_discrete_hmc_gibbs_runs_on_constraints_and_penalty(mdp, demonstrations, rng_key):
    """DiscreteHMCGibbs(NUTS) on a BICRL-like model: the use the implicit solver exists for."""

    def model(mdp, demonstrations):
        with numpyro.plate("state", mdp.n_states):
            constraints = numpyro.sample("constraints", dist.Bernoulli(probs=0.5))
        _penalty_model(mdp, constraints, demonstrations)

    mcmc = MCMC(DiscreteHMCGibbs(NUTS(model)), num_warmup=50, num_samples=50, progress_bar=False)
    mcmc.run(rng_key, mdp, demonstrations)
    samples = mcmc.get_samples()
    assert samples["constraints"].shape == (50, mdp.n_states)
    assert np.all(np.isfinite(np.asarray(samples["penalty"])))
