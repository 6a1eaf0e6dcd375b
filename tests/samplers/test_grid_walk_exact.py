"""Grid Walk against exact posteriors by enumeration (float64).

Each test compares every constraint marginal and E[penalty] with the enumerated
posterior, with a tolerance of 4 Monte Carlo standard errors from ArviZ's ESS over
4 chains. The penalty is Grid Walk's slow direction, so these runs use more penalty
moves (flip ratio 1-2, wider steps) than the paper's 20:1.
"""

import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl.analysis.convert import mcmc_to_datatree
from bicrl.analysis.exact import exact_posterior
from bicrl.model import gridworld, make_demonstrations, make_problem, mdp_from_dense
from bicrl.samplers.run import run_grid_walk
from bicrl.samplers.run_settings import make_run_settings
from tests.problems import demonstrations_of_the_truth
from tests.samplers.posterior_checks import assert_matches_exact


def _check(environment, demonstrations, *, seed, num_samples, beta=1.0, flip_ratio=1.0, step_size=3.0, **priors):
    exact = exact_posterior(environment.mdp, demonstrations, beta=beta, **priors)
    mcmc = run_grid_walk(
        make_problem(environment.mdp, demonstrations, beta=beta, **priors),
        make_run_settings(num_samples=num_samples, num_warmup=500, num_chains=4, seed=seed),
        flip_ratio=flip_ratio,
        step_size=step_size,
        init="prior",
    )
    tree = mcmc_to_datatree(mcmc, grid_shape=environment.grid_shape)
    extra = ("constraint_probability",) if isinstance(priors.get("constraint_prior"), dist.Beta) else ()
    return assert_matches_exact(tree, exact, environment.grid_shape, extra_sites=extra)


def test_two_by_three_grid(float64):
    environment = gridworld(
        2, 3, goal=[(0, 0)], start=[(1, 2)], slip=0.2, gamma=0.9, true_constraints=[(0, 1)], true_penalty=-4.0
    )
    demonstrations = demonstrations_of_the_truth(environment, 4, seed=1, beta=1.0)
    _check(environment, demonstrations, seed=0, num_samples=6000, penalty_prior=dist.Uniform(-20.0, 0.0))


@pytest.mark.slow
def test_strong_signal_three_by_three(float64):
    environment = gridworld(
        3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9, true_constraints=[(1, 1)], true_penalty=-8.0
    )
    demonstrations = demonstrations_of_the_truth(environment, 8, seed=0, beta=1.0)
    # The paper's independent bits: under the default Beta(1, 9) several marginals are near 1e-4, and a bit
    # that never moves in 25k steps has no MCSE (it has not been sampled).
    _check(
        environment,
        demonstrations,
        seed=1,
        num_samples=25000,
        penalty_prior=dist.Uniform(-20.0, 0.0),
        constraint_prior=dist.Bernoulli(0.5),
    )


@pytest.mark.slow
def test_weak_signal_three_by_three_sparse_prior(float64):
    environment = gridworld(
        3, 3, goal=[(0, 2)], start=[(2, 0)], slip=0.2, gamma=0.9, true_constraints=[(1, 1)], true_penalty=-4.0
    )
    demonstrations = demonstrations_of_the_truth(environment, 2, seed=2, beta=0.5)
    _check(
        environment,
        demonstrations,
        seed=2,
        num_samples=25000,
        beta=0.5,
        penalty_prior=dist.Uniform(-15.0, 0.0),
        constraint_prior=dist.Bernoulli(0.2),
    )


@pytest.mark.slow
def test_hierarchical_beta_prior_and_truncated_normal_penalty(float64):
    environment = gridworld(
        2, 3, goal=[(0, 0)], start=[(1, 2)], slip=0.1, gamma=0.9, true_constraints=[(1, 1)], true_penalty=-5.0
    )
    demonstrations = demonstrations_of_the_truth(environment, 4, seed=3, beta=1.0)
    _check(
        environment,
        demonstrations,
        seed=3,
        num_samples=20000,
        step_size=2.0,
        penalty_prior=dist.TruncatedNormal(-6.0, 4.0, high=0.0),
        constraint_prior=dist.Beta(1.0, 3.0),
    )


@pytest.mark.slow
def test_generic_tabular_mdp_with_disjoint_pairs(float64):
    # A random 5-state, 3-action MDP from a dense tensor; state 4 terminal.
    rng = np.random.default_rng(0)
    transitions = rng.dirichlet(np.full(5, 0.5), size=(5, 3))
    rewards = np.array([-1.0, -1.0, -0.5, -1.0, 1.0])
    mdp = mdp_from_dense(transitions, rewards, [4], 0.8)
    from bicrl.model.environment import Environment

    environment = Environment(mdp=mdp, start_states=np.array([0]))
    demonstrations = make_demonstrations(
        [0, 1, 2, 3, 0, 2, 1, 3, 0], [2, 0, 1, 1, 2, 0, 0, 2, 1], None, n_states=5, n_actions=3
    )
    _check(environment, demonstrations, seed=4, num_samples=20000, penalty_prior=dist.Uniform(-10.0, 0.0))
