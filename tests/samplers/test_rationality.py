"""A latent rationality: the model's site, its prior's validation, the log-beta move and which kernels take it."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from numpyro import handlers
from numpyro.infer.util import log_density

from bicrl.analysis.model_groups import pointwise_log_likelihood
from bicrl.model import bicrl_model, gridworld, make_problem
from bicrl.model.priors import validate_rationality_prior
from bicrl.samplers import GridWalk
from bicrl.samplers.rationality_moves import propose_log_rationality, rationality_prior_of
from bicrl.samplers.registry import KERNELS, run_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.problems import demonstrations_of_the_truth

BETA_PRIOR = dist.LogNormal(0.0, 1.0)


@pytest.fixture(scope="module")
def tiny():
    """2 x 2 grid, two trajectories: the smallest problem whose kernels compile in a second or two."""
    environment = gridworld(
        2, 2, goal=[(0, 0)], start=[(1, 1)], slip=0.1, gamma=0.9, true_constraints=[(0, 1)], true_penalty=-5.0
    )
    return environment, demonstrations_of_the_truth(environment, 2, seed=1, beta=1.0)


def test_log_rationality_proposal_is_positive_with_its_jacobian(rng_key):
    beta = jnp.asarray([0.01, 1.0, 50.0])
    proposal, correction = propose_log_rationality(rng_key, beta, 0.7)
    assert np.all(np.asarray(proposal) > 0)
    np.testing.assert_allclose(
        np.asarray(correction), np.log(np.asarray(proposal)) - np.log(np.asarray(beta)), rtol=1e-5
    )
    again, _ = propose_log_rationality(rng_key, beta, 0.7)
    np.testing.assert_array_equal(np.asarray(again), np.asarray(proposal))


@pytest.mark.parametrize("prior", [dist.LogNormal(0.0, 1.0), dist.Gamma(2.0, 1.0), dist.Uniform(0.1, 5.0)])
def test_positive_priors_are_accepted(prior):
    assert validate_rationality_prior(prior) is prior


@pytest.mark.parametrize(
    "prior, fragment",
    [
        (dist.Normal(0.0, 1.0), "positive support"),
        (dist.Uniform(-1.0, 5.0), "positive support"),
        (dist.Bernoulli(0.5), "continuous"),
        (dist.LogNormal(jnp.zeros(2), 1.0), "scalar"),
        ("LogNormal(0, 1)", "numpyro distribution"),
    ],
)
def test_make_problem_refuses_a_bad_beta_prior_naming_it(tiny, prior, fragment):
    environment, demonstrations = tiny
    with pytest.raises(ValueError, match=f"^beta_prior .*{fragment}"):
        make_problem(environment.mdp, demonstrations, beta_prior=prior)


def test_beta_prior_adds_the_site_and_only_then(tiny, rng_key):
    environment, demonstrations = tiny
    fixed = make_problem(environment.mdp, demonstrations, beta=2.0)
    latent = make_problem(environment.mdp, demonstrations, beta_prior=BETA_PRIOR)
    assert "beta_prior" not in fixed.model_kwargs() and fixed.model_kwargs()["beta"] == 2.0
    trace = handlers.trace(handlers.seed(bicrl_model, rng_key)).get_trace(*latent.model_args(), **latent.model_kwargs())
    assert trace["beta"]["type"] == "sample" and trace["beta"]["fn"] is BETA_PRIOR
    assert rationality_prior_of(bicrl_model, latent.model_args(), latent.model_kwargs()) is BETA_PRIOR
    assert rationality_prior_of(bicrl_model, fixed.model_args(), fixed.model_kwargs()) is None
    # The latent site at beta = 2 has the fixed model's log density plus its own prior's.
    point = {"constraints": jnp.asarray([0, 1, 0, 0]), "penalty": jnp.asarray(-5.0), "constraint_probability": 0.2}
    fixed_log_joint = log_density(bicrl_model, fixed.model_args(), fixed.model_kwargs(), point)[0]
    latent_log_joint = log_density(
        bicrl_model, latent.model_args(), latent.model_kwargs(), {**point, "beta": jnp.asarray(2.0)}
    )[0]
    expected = fixed_log_joint + BETA_PRIOR.log_prob(2.0)
    assert float(latent_log_joint) == pytest.approx(float(expected), rel=1e-6)


@pytest.mark.parametrize("name", [name for name, spec in KERNELS.items() if not spec.latent_rationality])
def test_kernels_that_cannot_move_beta_refuse_it_in_one_line(tiny, name):
    environment, demonstrations = tiny
    problem = make_problem(environment.mdp, demonstrations, beta_prior=BETA_PRIOR)
    with pytest.raises(ValueError, match="cannot sample a latent 'beta'") as error:
        run_sampler(name, problem, make_run_settings(num_samples=2, num_chains=1, seed=0))
    assert "\n" not in str(error.value)


# A long compile-bound case: in the slow run, which CI runs too (benchmarks/README.md, "Wall time of the test suite").
@pytest.mark.slow
def test_grid_walk_moves_beta_and_keeps_it_in_support(tiny):
    environment, demonstrations = tiny
    # A bounded prior: a proposal beyond 3 must be refused (NumPyro's Uniform.log_prob does not check).
    problem = make_problem(environment.mdp, demonstrations, beta_prior=dist.Uniform(0.2, 3.0))
    mcmc = run_sampler(
        "gridwalk", problem, make_run_settings(num_samples=300, num_chains=2, seed=0), flip_ratio=1.0, step_size=3.0
    )
    beta = np.asarray(mcmc.get_samples(group_by_chain=True)["beta"])
    assert beta.shape == (2, 300)
    assert np.all((beta >= 0.2) & (beta <= 3.0))
    assert np.unique(beta).size > 50  # it moves


def test_grid_walk_without_a_beta_prior_has_no_beta(tiny):
    kernel = GridWalk()
    environment, demonstrations = tiny
    problem = make_problem(environment.mdp, demonstrations)
    state = kernel.init(jax.random.key(0), 0, None, problem.model_args(), problem.model_kwargs())
    assert "beta" not in state.z


@pytest.mark.slow
@pytest.mark.parametrize("name", [name for name, spec in KERNELS.items() if spec.latent_rationality])
def test_kernels_that_take_a_latent_beta_sample_it(tiny, name):
    environment, demonstrations = tiny
    problem = make_problem(environment.mdp, demonstrations, beta_prior=BETA_PRIOR)
    mcmc = run_sampler(name, problem, make_run_settings(num_samples=100, num_warmup=20, num_chains=2, seed=0))
    beta = np.asarray(mcmc.get_samples(group_by_chain=True)["beta"])
    assert beta.shape == (2, 100) and np.all(beta > 0) and np.unique(beta).size > 10


def test_pointwise_log_likelihood_takes_each_draws_beta(tiny):
    environment, demonstrations = tiny
    constraints = np.asarray([[0, 1, 0, 0], [0, 0, 0, 0], [1, 1, 0, 0]], np.int32)
    penalty = np.asarray([-5.0, -1.0, -12.0], np.float32)
    betas = np.asarray([0.5, 1.0, 3.0], np.float32)
    per_pair, _, _ = pointwise_log_likelihood(environment.mdp, demonstrations, constraints, penalty, betas)
    for draw, beta in enumerate(betas):
        one, _, _ = pointwise_log_likelihood(
            environment.mdp, demonstrations, constraints[draw : draw + 1], penalty[draw : draw + 1], float(beta)
        )
        np.testing.assert_allclose(per_pair[draw], one[0], rtol=1e-6)
