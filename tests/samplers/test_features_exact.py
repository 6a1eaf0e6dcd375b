"""Feature constraints: enumeration of the 2^K feature bits, and gibbs and Grid Walk against it.

A 3 x 3 grid whose nine states carry three features (``lava`` on the centre and a corner,
``grass`` on two cells and the centre, ``mud`` on three others); the truth constrains
``lava`` alone. Three Boltzmann trajectories leave ``lava`` and ``grass`` uncertain. The
slow tests compare each feature's marginal and E[penalty] of 4 chains (float64) with the
enumeration, within 4 MCSE.
"""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from numpyro.infer.util import log_density

from bicrl.analysis.convert import mcmc_to_datatree
from bicrl.analysis.exact import exact_posterior
from bicrl.model import bicrl_model, gridworld, make_problem, simulate_boltzmann_demonstrations
from bicrl.model.bicrl_model import constraint_log_likelihood
from bicrl.model.features import state_constraints
from bicrl.samplers.registry import KERNELS, run_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.samplers.test_kernels_exact import RANDOM_WALK, assert_close_to_exact

NAMES = ("lava", "grass", "mud")
PRIORS = {"penalty_prior": dist.Uniform(-20.0, -2.0)}
# (sampler, settings, kept draws per chain), as in test_kernels_exact.py.
RUNS = {"gibbs": ("gibbs", {}, 1500), "gridwalk": ("gridwalk", RANDOM_WALK, 8000)}


def feature_matrix():
    features = np.zeros((9, 3), np.int32)
    features[[4, 2], 0] = 1
    features[[1, 5, 4], 1] = 1
    features[[3, 6, 7], 2] = 1
    return features


def feature_problem(n_trajectories=3):
    environment = gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9, true_penalty=-8.0)
    features = feature_matrix()
    truth = state_constraints(features, np.array([1, 0, 0]))
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(3), environment.mdp, truth, -8.0, 1.0, n_trajectories, environment.start_states
    )
    return environment, demonstrations, features


def test_the_model_reads_feature_bits_as_the_states_they_mark(float64):
    environment, demonstrations, features = feature_problem()
    problem = make_problem(environment.mdp, demonstrations, features=features, feature_names=NAMES, **PRIORS)
    bits = jnp.array([0, 1, 0], jnp.int32)
    log_joint, trace = log_density(
        bicrl_model,
        problem.model_args(),
        problem.model_kwargs(),
        {"constraints": bits, "penalty": -5.0, "constraint_probability": 0.2},
    )
    assert trace["constraints"]["value"].shape == (3,)
    expected = constraint_log_likelihood(
        environment.mdp, demonstrations, state_constraints(features, bits), jnp.asarray(-5.0), 1.0
    )[0]
    assert float(trace["log_likelihood"]["fn"].log_factor) == pytest.approx(float(expected), rel=1e-12)


def test_enumeration_over_features_equals_enumeration_over_the_states_they_mark(float64):
    # Every feature vector maps to a state vector: the feature posterior is the state
    # enumeration restricted to those vectors, with the feature prior.
    environment, demonstrations, features = feature_problem()
    exact = exact_posterior(environment.mdp, demonstrations, features=features, n_panels=4, **PRIORS)
    assert exact.configurations.shape == (8, 3)
    assert exact.constraint_marginals.shape == (3,)
    np.testing.assert_allclose(exact.configuration_probabilities.sum(), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        exact.constraint_marginals, exact.configuration_probabilities @ exact.configurations, atol=1e-12
    )


@pytest.mark.parametrize("name", [name for name, spec in KERNELS.items() if not spec.feature_constraints])
def test_kernels_not_tested_with_features_are_refused_by_name(name):
    environment, demonstrations, features = feature_problem()
    problem = make_problem(environment.mdp, demonstrations, features=features, **PRIORS)
    with pytest.raises(ValueError, match=f"^sampler {name}: feature constraints"):
        run_sampler(name, problem, make_run_settings(num_samples=10, num_chains=1, seed=0))


@pytest.mark.slow
@pytest.mark.parametrize("run", list(RUNS))
def test_feature_constraints_match_the_exact_posterior(float64, run):
    environment, demonstrations, features = feature_problem()
    exact = exact_posterior(environment.mdp, demonstrations, features=features, n_panels=20, **PRIORS)
    # The data leave two features uncertain: the check is not of bits pinned at 0 or 1.
    assert 0.05 < exact.constraint_marginals[0] < 0.95 and 0.05 < exact.constraint_marginals[1] < 0.95
    name, settings, num_samples = RUNS[run]
    mcmc = run_sampler(
        name,
        make_problem(environment.mdp, demonstrations, features=features, feature_names=NAMES, **PRIORS),
        make_run_settings(num_samples=num_samples, num_chains=4, seed=1),
        init="prior",
        **settings,
    )
    tree = mcmc_to_datatree(mcmc, feature_names=NAMES)
    constraints = tree["posterior"]["constraints"]
    assert constraints.dims == ("chain", "draw", "feature")
    assert constraints.coords["feature"].values.tolist() == list(NAMES)
    assert_close_to_exact(tree, exact)
