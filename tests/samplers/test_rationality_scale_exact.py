"""A hierarchical rationality (a shared ``beta_scale``): enumeration, and Grid Walk and gibbs against it.

The two demonstrators of ``test_demonstrators_exact.py`` (beta 0.3 and 3 on its 3 x 3 grid),
``beta_scale ~ LogNormal(0, 1)`` and, given it, ``beta_d / beta_scale ~ LogNormal(0, 0.5)``
independently; ``penalty ~ Uniform(-20, -2)`` (why -2: see ``test_rationality_exact.py``) and
the default hierarchical constraint prior. The slow tests compare every constraint marginal,
E[penalty], E[p], each demonstrator's E[beta] and E[beta_scale] of 4 chains (float64) with the
enumeration, within 4 MCSE.
"""

import arviz_stats as az
import numpy as np
import numpyro.distributions as dist
import pytest
from jax.scipy.special import logsumexp

from bicrl.analysis.convert import mcmc_to_datatree
from bicrl.analysis.exact import _quadrature, exact_posterior
from bicrl.model import RATIONALITY_SCALE_SITE, make_problem
from bicrl.samplers.registry import run_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.samplers.test_demonstrators_exact import (
    NAMES,
    RUNS,
    _grid,
    two_beta_log_likelihood_table,
    two_demonstrators,
)
from tests.samplers.test_kernels_exact import N_MCSE, assert_close_to_exact

PRIORS = {
    "penalty_prior": dist.Uniform(-20.0, -2.0),
    "beta_prior": dist.LogNormal(0.0, 0.5),
    "beta_scale_prior": dist.LogNormal(0.0, 1.0),
}


def test_the_looped_rule_equals_the_full_tensor_grid(float64):
    # 2 x 2 grid: 16 constraint vectors x 8 penalty nodes x 8 scale nodes x 8 x 8 beta nodes, summed in full.
    environment = _grid(2, 2)
    demonstrations = two_demonstrators(environment, n_trajectories=3)
    penalty_prior, beta_prior, scale_prior = dist.Uniform(-10.0, -1.0), PRIORS["beta_prior"], dist.Gamma(3.0, 2.0)
    beta_range, scale_range = (0.05, 20.0), (0.1, 8.0)
    exact = exact_posterior(
        environment.mdp, demonstrations, penalty_prior=penalty_prior, beta_prior=beta_prior, n_panels=1,
        n_beta_panels=1, beta_range=beta_range, beta_scale_prior=scale_prior, scale_range=scale_range,
        n_scale_panels=1,
    )  # fmt: skip
    assert exact.rationality_mean.shape == (2,) and np.ndim(exact.rationality_scale_mean) == 0

    log_betas, log_beta_weights = _quadrature(*np.log(beta_range), 1, 8)
    log_scales, log_scale_weights = _quadrature(*np.log(scale_range), 1, 8)
    betas, scales = np.exp(log_betas), np.exp(log_scales)
    penalties, penalty_weights = _quadrature(-10.0, -1.0, 1, 8)
    configurations, log_prior_configurations, log_likelihood = two_beta_log_likelihood_table(
        environment, demonstrations, betas, penalties
    )
    first, second = np.meshgrid(betas, betas, indexing="ij")
    # p(beta | s) = LogNormal(0, 0.5) at beta / s, over s; in the measure of log(beta) and log(s).
    log_conditional = (
        np.asarray(beta_prior.log_prob(betas[None, :] / scales[:, None])) - log_scales[:, None] + log_betas[None, :]
    ) + np.log(log_beta_weights)[None, :]  # (K, B)
    log_scale_measure = np.asarray(scale_prior.log_prob(scales)) + log_scales + np.log(log_scale_weights)
    log_joint = (
        log_likelihood[:, :, None]
        + log_prior_configurations[:, None, None, None, None]
        + (np.asarray(penalty_prior.log_prob(penalties)) + np.log(penalty_weights))[None, :, None, None, None]
        + log_scale_measure[None, None, :, None, None]
        + (log_conditional[:, :, None] + log_conditional[:, None, :])[None, None]
    )  # (C, G, K, B, B)
    log_evidence = float(logsumexp(log_joint))
    weights = np.exp(log_joint - log_evidence)
    np.testing.assert_allclose(exact.log_evidence, log_evidence, rtol=1e-12)
    np.testing.assert_allclose(exact.rationality_mean, [np.sum(weights * first), np.sum(weights * second)], rtol=1e-10)
    np.testing.assert_allclose(
        exact.rationality_scale_mean, np.sum(weights.sum(axis=(0, 1, 3, 4)) * scales), rtol=1e-10
    )
    np.testing.assert_allclose(exact.constraint_marginals, weights.sum(axis=(1, 2, 3, 4)) @ configurations, atol=1e-12)


def test_the_shared_scale_pulls_the_betas_together(float64):
    environment = _grid(2, 2)
    demonstrations = two_demonstrators(environment, n_trajectories=3)
    options = {"n_panels": 4, "n_beta_panels": 6, "n_scale_panels": 6}
    hierarchical = exact_posterior(environment.mdp, demonstrations, **options, **PRIORS)
    # Independent betas with the marginal prior of one beta under the hierarchy: log beta ~ N(0, 1^2 + 0.5^2).
    independent = exact_posterior(
        environment.mdp, demonstrations, n_panels=4, n_beta_panels=6, penalty_prior=PRIORS["penalty_prior"],
        beta_prior=dist.LogNormal(0.0, np.sqrt(1.25)),
    )  # fmt: skip
    # Same prior for each beta alone; the shared scale makes them dependent, so the careless
    # demonstrator's beta is pulled up and the careful one's down.
    hierarchical_ratio = hierarchical.rationality_mean[1] / hierarchical.rationality_mean[0]
    independent_ratio = independent.rationality_mean[1] / independent.rationality_mean[0]
    assert 1.0 < hierarchical_ratio < independent_ratio
    assert hierarchical.rationality_scale_sd > 0


def test_a_scale_prior_needs_a_beta_prior_and_two_demonstrators(float64):
    environment = _grid(2, 2)
    demonstrations = two_demonstrators(environment, n_trajectories=1)
    scale_prior = PRIORS["beta_scale_prior"]
    with pytest.raises(ValueError, match="beta_scale_prior needs a beta_prior"):
        make_problem(environment.mdp, demonstrations, beta_scale_prior=scale_prior)
    pooled = demonstrations._replace(demonstrator=None, demonstrator_names=None)
    with pytest.raises(ValueError, match="two or more demonstrators .* got no demonstrator column"):
        make_problem(environment.mdp, pooled, beta_prior=PRIORS["beta_prior"], beta_scale_prior=scale_prior)
    alone = demonstrations._replace(demonstrator=np.zeros_like(demonstrations.state), demonstrator_names=("solo",))
    with pytest.raises(ValueError, match="got only demonstrator 'solo'"):
        make_problem(environment.mdp, alone, beta_prior=PRIORS["beta_prior"], beta_scale_prior=scale_prior)
    with pytest.raises(ValueError, match="beta_scale_prior must have positive support"):
        make_problem(
            environment.mdp, demonstrations, beta_prior=PRIORS["beta_prior"], beta_scale_prior=dist.Normal(0.0, 1.0)
        )
    with pytest.raises(ValueError, match="beta_scale_prior needs a beta_prior and demonstrations"):
        exact_posterior(environment.mdp, pooled, beta_prior=PRIORS["beta_prior"], beta_scale_prior=scale_prior)


@pytest.mark.slow
@pytest.mark.parametrize("run", list(RUNS))
def test_a_shared_scale_matches_the_exact_posterior(float64, run):
    environment = _grid(3, 3)
    demonstrations = two_demonstrators(environment)
    exact = exact_posterior(
        environment.mdp, demonstrations, n_panels=20, n_beta_panels=12, n_scale_panels=8, **PRIORS
    )  # fmt: skip
    name, settings, num_samples = RUNS[run]
    mcmc = run_sampler(
        name,
        make_problem(environment.mdp, demonstrations, **PRIORS),
        make_run_settings(num_samples=num_samples, num_chains=4, seed=1),
        init="prior",
        **settings,
    )
    tree = mcmc_to_datatree(
        mcmc, grid_shape=environment.grid_shape, demonstrator_names=demonstrations.demonstrator_names
    )
    scale = tree["posterior"][RATIONALITY_SCALE_SITE]
    assert scale.dims == ("chain", "draw")
    assert tree["posterior"]["beta"].coords["demonstrator"].values.tolist() == list(NAMES)
    report = assert_close_to_exact(tree, exact, environment.grid_shape, extra_sites=("constraint_probability",))
    mcse = az.mcse(tree, var_names=["beta", RATIONALITY_SCALE_SITE])
    sampled_beta = tree["posterior"]["beta"].mean(dim=("chain", "draw")).values
    sampled_scale = float(scale.mean())
    report = (
        f"{report}\nbeta sampled {sampled_beta} exact {exact.rationality_mean} mcse {mcse['beta'].values}"
        f"\nbeta_scale sampled {sampled_scale:.4f} exact {exact.rationality_scale_mean:.4f} "
        f"mcse {float(mcse[RATIONALITY_SCALE_SITE]):.4f}"
    )
    print(report)
    assert np.all(np.abs(sampled_beta - exact.rationality_mean) <= N_MCSE * mcse["beta"].values), report
    assert abs(sampled_scale - exact.rationality_scale_mean) <= N_MCSE * float(mcse[RATIONALITY_SCALE_SITE]), report
