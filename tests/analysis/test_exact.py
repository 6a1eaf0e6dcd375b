"""``exact_posteriors``: one likelihood table shared by several constraint priors, the same answers as one at a time."""

from __future__ import annotations

import jax
import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl.analysis.exact import exact_posterior, exact_posteriors
from bicrl.model import gridworld, simulate_boltzmann_demonstrations


def test_shared_table_gives_each_priors_own_posterior(float64):
    environment = gridworld(2, 3, goal=[(0, 0)], start=[(1, 2)], slip=0.2, gamma=0.9, true_constraints=[(1, 1)])
    truth = np.asarray(environment.true_constraints, np.int32)
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(1), environment.mdp, truth, -8.0, 1.0, 6, environment.start_states
    )
    priors = [dist.Bernoulli(probs=0.5), dist.Beta(1.0, 9.0)]
    shared = exact_posteriors(environment.mdp, demonstrations, constraint_priors=priors, n_panels=10)
    assert len(shared) == 2
    for prior, posterior in zip(priors, shared, strict=True):
        alone = exact_posterior(environment.mdp, demonstrations, constraint_prior=prior, n_panels=10)
        np.testing.assert_allclose(posterior.constraint_marginals, alone.constraint_marginals, rtol=1e-12)
        assert posterior.penalty_mean == alone.penalty_mean and posterior.log_evidence == alone.log_evidence
        # The quadrature weights integrate the density to one.
        assert abs(np.sum(posterior.penalty_density * posterior.penalty_weights) - 1.0) < 1e-10
    # The priors differ, so the posteriors do (the test could not pass with one prior's answer twice).
    assert abs(shared[0].log_evidence - shared[1].log_evidence) > 1e-3
    assert shared[0].constraint_probability_mean is None and 0 < shared[1].constraint_probability_mean < 1


def _beta_problem():
    environment = gridworld(2, 3, goal=[(0, 0)], start=[(1, 2)], slip=0.2, gamma=0.9, true_constraints=[(1, 1)])
    truth = np.asarray(environment.true_constraints, np.int32)
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(1), environment.mdp, truth, -8.0, 1.0, 6, environment.start_states
    )
    return environment, demonstrations


def test_a_beta_prior_near_a_point_mass_gives_the_fixed_beta_posterior(float64):
    environment, demonstrations = _beta_problem()
    fixed = exact_posterior(environment.mdp, demonstrations, beta=1.3, n_panels=10)
    latent = exact_posterior(
        environment.mdp, demonstrations, n_panels=10, beta_prior=dist.LogNormal(np.log(1.3), 1e-4), n_beta_panels=4
    )
    np.testing.assert_allclose(latent.constraint_marginals, fixed.constraint_marginals, rtol=1e-5, atol=1e-8)
    assert abs(latent.penalty_mean - fixed.penalty_mean) < 1e-4
    assert abs(latent.rationality_mean - 1.3) < 1e-3 and latent.rationality_sd < 1e-3
    assert fixed.rationality_mean is None and fixed.rationality_sd is None


def test_the_beta_rule_converges_and_the_data_move_beta(float64):
    environment, demonstrations = _beta_problem()
    prior = dist.LogNormal(0.0, 1.0)
    coarse, fine = (
        exact_posterior(environment.mdp, demonstrations, n_panels=10, beta_prior=prior, n_beta_panels=panels)
        for panels in (8, 16)
    )
    # 8 panels of 8 nodes on log(beta) already agree with 16 to a few parts in a million.
    assert coarse.rationality_mean == pytest.approx(fine.rationality_mean, rel=1e-5)
    np.testing.assert_allclose(coarse.constraint_marginals, fine.constraint_marginals, rtol=1e-5, atol=1e-9)
    # The prior mean of LogNormal(0, 1) is e^0.5 = 1.65: the demonstrations (of beta 1) pull it away.
    assert abs(fine.rationality_mean - np.exp(0.5)) > 0.1


def test_a_beta_prior_without_icdf_needs_a_range():
    environment, demonstrations = _beta_problem()
    with pytest.raises(ValueError, match="beta_range is needed"):
        exact_posterior(environment.mdp, demonstrations, beta_prior=dist.Gamma(2.0, 1.0))
