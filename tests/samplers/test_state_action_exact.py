"""State-action constraints: enumeration over the free (state, action) bits, and gibbs and Grid Walk against it.

A 3 x 3 grid (36 state-action bits) whose Bernoulli(0.3) prior leaves six bits free and
pins the other 30 off (p = 0): ``up`` and ``left`` at (2, 2), the start, and at (1, 2),
``up`` at (2, 1) and (1, 1). The expert avoids ``up`` at the start and ``left`` at (1, 2);
its three Boltzmann trajectories leave ``up`` at the start and both bits of (1, 2), which
they never visit, uncertain. The slow tests compare each bit's marginal and E[penalty] of
4 chains (float64) with the enumeration, within 4 MCSE.
"""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl.analysis.convert import mcmc_to_datatree, samples_to_datatree
from bicrl.analysis.exact import exact_posterior
from bicrl.model import gridworld, make_problem, simulate_boltzmann_demonstrations
from bicrl.model.gridworld import ACTION_NAMES
from bicrl.samplers.registry import KERNELS, run_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.samplers.test_kernels_exact import RANDOM_WALK, assert_close_to_exact

N_ACTIONS = 4
UP, DOWN, LEFT, RIGHT = range(N_ACTIONS)
# (row, col, action) of the bits the prior leaves free.
FREE_PAIRS = ((2, 2, UP), (2, 2, LEFT), (1, 2, UP), (1, 2, LEFT), (2, 1, UP), (1, 1, UP))
PENALTY_PRIOR = dist.Uniform(-20.0, -2.0)
# (sampler, settings, kept draws per chain), as in test_kernels_exact.py.
RUNS = {"gibbs": ("gibbs", {}, 1500), "gridwalk": ("gridwalk", RANDOM_WALK, 8000)}


def bit_of(row, col, action, cols=3):
    """The index of (row, col, action) among the flat, state-major bits."""
    return (row * cols + col) * N_ACTIONS + action


FREE_BITS = [bit_of(*pair) for pair in FREE_PAIRS]


def state_action_problem():
    environment = gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9, true_penalty=-8.0)
    truth = np.zeros((9, N_ACTIONS), np.int32)
    truth[8, UP] = truth[5, LEFT] = 1
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(3), environment.mdp, truth, -8.0, 1.0, 3, environment.start_states
    )
    probabilities = np.zeros(9 * N_ACTIONS)
    probabilities[FREE_BITS] = 0.3
    priors = {"penalty_prior": PENALTY_PRIOR, "constraint_prior": dist.Bernoulli(probs=jnp.asarray(probabilities))}
    return environment, demonstrations, priors


def test_enumeration_covers_the_free_bits_and_holds_the_pinned_ones(float64):
    environment, demonstrations, priors = state_action_problem()
    exact = exact_posterior(environment.mdp, demonstrations, constraint_on="state_action", n_panels=4, **priors)
    assert exact.configurations.shape == (2 ** len(FREE_BITS), 36)
    pinned = np.setdiff1d(np.arange(36), FREE_BITS)
    assert np.all(exact.configurations[:, pinned] == 0)
    np.testing.assert_allclose(exact.configuration_probabilities.sum(), 1.0, atol=1e-12)
    np.testing.assert_array_equal(exact.constraint_marginals[pinned], 0.0)


def test_enumeration_refuses_too_many_free_bits(float64):
    environment, demonstrations, _ = state_action_problem()
    with pytest.raises(ValueError, match="^constraint_on: 36 state-action bits are free"):
        exact_posterior(
            environment.mdp,
            demonstrations,
            constraint_on="state_action",
            penalty_prior=PENALTY_PRIOR,
            constraint_prior=dist.Bernoulli(0.5),
        )


@pytest.mark.parametrize("name", [name for name, spec in KERNELS.items() if not spec.state_action_constraints])
def test_kernels_not_tested_with_state_action_bits_are_refused_by_name(name):
    environment, demonstrations, priors = state_action_problem()
    problem = make_problem(environment.mdp, demonstrations, constraint_on="state_action", **priors)
    with pytest.raises(ValueError, match=f"^sampler {name}: state-action constraints"):
        run_sampler(name, problem, make_run_settings(num_samples=10, num_chains=1, seed=0))


# gibbs compiles its sweep for ~14 s: slow; Grid Walk keeps the check in the default suite.
@pytest.mark.parametrize("run", [pytest.param("gibbs", marks=pytest.mark.slow), "gridwalk"])
def test_arviz_names_the_row_col_and_action_of_every_bit(run):
    environment, demonstrations, priors = state_action_problem()
    name, settings, _ = RUNS[run]
    problem = make_problem(environment.mdp, demonstrations, constraint_on="state_action", **priors)
    mcmc = run_sampler(name, problem, make_run_settings(num_samples=20, num_warmup=5, num_chains=1, seed=0), **settings)
    tree = mcmc_to_datatree(mcmc, grid_shape=(3, 3), action_names=ACTION_NAMES)
    constraints = tree["posterior"]["constraints"]
    assert constraints.dims == ("chain", "draw", "row", "col", "action")
    assert constraints.coords["action"].values.tolist() == ["up", "down", "left", "right"]
    flat = np.asarray(mcmc.get_samples(group_by_chain=True)["constraints"])
    # The bit s * A + a sits at (row, col, action) = (s // 3, s % 3, a).
    np.testing.assert_array_equal(constraints.values, flat.reshape(1, 20, 3, 3, N_ACTIONS))
    pinned = np.setdiff1d(np.arange(36), FREE_BITS)
    assert np.all(flat[..., pinned] == 0)


@pytest.mark.slow
@pytest.mark.parametrize("run", list(RUNS))
def test_state_action_constraints_match_the_exact_posterior(float64, run):
    environment, demonstrations, priors = state_action_problem()
    exact = exact_posterior(environment.mdp, demonstrations, constraint_on="state_action", n_panels=20, **priors)
    # The data leave three bits uncertain: the check is not of bits pinned at 0 or 1.
    assert np.sum((exact.constraint_marginals > 0.05) & (exact.constraint_marginals < 0.95)) >= 3
    name, settings, num_samples = RUNS[run]
    mcmc = run_sampler(
        name,
        make_problem(environment.mdp, demonstrations, constraint_on="state_action", **priors),
        make_run_settings(num_samples=num_samples, num_chains=4, seed=1),
        init="prior",
        **settings,
    )
    tree = mcmc_to_datatree(mcmc, grid_shape=(3, 3), action_names=ACTION_NAMES)
    assert tree["posterior"]["constraints"].dims == ("chain", "draw", "row", "col", "action")
    # Compared bit by bit in the flat, state-major order of the enumeration.
    samples = mcmc.get_samples(group_by_chain=True)
    flat = samples_to_datatree({name: np.asarray(samples[name]) for name in ("constraints", "penalty")})
    assert_close_to_exact(flat, exact)
