"""One beta per demonstrator: enumeration on a tensor grid, and Grid Walk and gibbs against it.

Two demonstrators on the 3 x 3 grid of ``test_rationality_exact.py`` (the same truth), one
nearly random (beta 0.3) and one near-greedy (beta 3), five trajectories each;
``beta_d ~ LogNormal(0, 1)`` independently, ``penalty ~ Uniform(-20, -2)`` (why -2: see
``test_rationality_exact.py``) and the default hierarchical constraint prior. The slow tests
compare every constraint marginal, E[penalty], E[p] and each demonstrator's E[beta] of 4
chains (float64) with the enumeration, within 4 MCSE.
"""

import arviz_stats as az
import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from jax.scipy.special import logsumexp

from bicrl.analysis.convert import mcmc_to_datatree
from bicrl.analysis.exact import _log_prior_configurations, _log_rationality_range, _quadrature, exact_posterior
from bicrl.model import gridworld, make_demonstrations, make_problem
from bicrl.model.bicrl_model import constraint_log_likelihood
from bicrl.model.likelihood import boltzmann_log_likelihood
from bicrl.model.priors import default_constraint_prior
from bicrl.samplers.registry import run_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.problems import demonstrations_of_the_truth
from tests.samplers.test_kernels_exact import N_MCSE, RANDOM_WALK, assert_close_to_exact

PRIORS = {"penalty_prior": dist.Uniform(-20.0, -2.0), "beta_prior": dist.LogNormal(0.0, 1.0)}
NAMES = ("careless", "careful")
# (sampler, settings, kept draws per chain), as in test_rationality_exact.py.
RUNS = {"gibbs": ("gibbs", {}, 1500), "gridwalk": ("gridwalk", RANDOM_WALK, 8000)}


def two_demonstrators(environment, betas=(0.3, 3.0), n_trajectories=5):
    """Boltzmann trajectories of the environment's truth by two demonstrators of rationality ``betas``."""
    parts = []
    for index, beta in enumerate(betas):
        pairs = demonstrations_of_the_truth(environment, n_trajectories, seed=10 + index, beta=beta)
        parts.append(
            (pairs.state, pairs.action, np.asarray(pairs.trajectory) + 100 * index, np.full(pairs.n_pairs, index))
        )
    state, action, trajectory, demonstrator = (
        np.concatenate([np.asarray(part) for part in column]) for column in zip(*parts, strict=True)
    )
    return make_demonstrations(
        state,
        action,
        trajectory,
        n_states=environment.mdp.n_states,
        n_actions=environment.mdp.n_actions,
        demonstrator=demonstrator,
        demonstrator_names=NAMES,
    )


def _grid(rows, cols):
    return gridworld(
        rows, cols, goal=[(0, 0)], start=[(rows - 1, cols - 1)], slip=0.1, gamma=0.9,
        true_constraints=[(rows // 2, cols // 2)], true_penalty=-8.0,
    )  # fmt: skip


def two_beta_log_likelihood_table(environment, demonstrations, betas, penalties):
    """Brute-force log-likelihood of a 2 x 2 grid's two demonstrators on every node of the full tensor grid.

    Returns
    -------
    configurations : ndarray, shape (16, 4)
        Every constraint vector.
    log_prior_configurations : ndarray, shape (16,)
        Under the default constraint prior.
    log_likelihood : ndarray, shape (16, G, B, B)
        At every configuration, penalty node and pair of beta nodes (first, second demonstrator's).
    """
    configurations = (np.arange(16)[:, None] >> np.arange(4)[None]) & 1
    log_prior_configurations, _ = _log_prior_configurations(default_constraint_prior(), configurations)
    first, second = np.meshgrid(betas, betas, indexing="ij")

    @jax.jit
    def table(constraints, penalty):
        q_values = constraint_log_likelihood(environment.mdp, demonstrations, constraints, penalty, 1.0)[1].q_values
        pair = jax.vmap(lambda a, b: boltzmann_log_likelihood(q_values, demonstrations, jnp.stack([a, b])))
        return jax.vmap(pair)(jnp.asarray(first), jnp.asarray(second))

    log_likelihood = np.array([[np.asarray(table(jnp.asarray(c), r)) for r in penalties] for c in configurations])
    return configurations, log_prior_configurations, log_likelihood


def test_the_factorised_rule_equals_the_full_tensor_grid(float64):
    # 2 x 2 grid: 16 constraint vectors x 8 penalty nodes x 8 x 8 beta nodes, summed in full.
    environment = _grid(2, 2)
    demonstrations = two_demonstrators(environment, n_trajectories=3)
    penalty_prior, beta_prior = dist.Uniform(-10.0, -1.0), PRIORS["beta_prior"]
    exact = exact_posterior(
        environment.mdp, demonstrations, penalty_prior=penalty_prior, beta_prior=beta_prior,
        n_panels=1, n_beta_panels=1,
    )  # fmt: skip
    assert exact.rationality_mean.shape == (2,) and exact.rationality_sd.shape == (2,)

    log_betas, log_weights = _quadrature(*_log_rationality_range(beta_prior, None), 1, 8)
    betas = np.exp(log_betas)
    log_measure = np.asarray(beta_prior.log_prob(betas)) + log_betas + np.log(log_weights)
    penalties, penalty_weights = _quadrature(-10.0, -1.0, 1, 8)
    configurations, log_prior_configurations, log_joint = two_beta_log_likelihood_table(
        environment, demonstrations, betas, penalties
    )
    first, second = np.meshgrid(betas, betas, indexing="ij")
    log_joint = (
        log_joint
        + log_prior_configurations[:, None, None, None]
        + (np.asarray(penalty_prior.log_prob(penalties)) + np.log(penalty_weights))[None, :, None, None]
        + (log_measure[:, None] + log_measure[None, :])[None, None]
    )
    log_evidence = float(logsumexp(log_joint))
    weights = np.exp(log_joint - log_evidence)
    np.testing.assert_allclose(exact.log_evidence, log_evidence, rtol=1e-12)
    np.testing.assert_allclose(exact.rationality_mean, [np.sum(weights * first), np.sum(weights * second)], rtol=1e-10)
    np.testing.assert_allclose(exact.constraint_marginals, weights.sum(axis=(1, 2, 3)) @ configurations, atol=1e-12)


def test_one_beta_per_demonstrator_differs_from_one_shared_beta(float64):
    environment = _grid(2, 2)
    demonstrations = two_demonstrators(environment, n_trajectories=3)
    per_demonstrator = exact_posterior(environment.mdp, demonstrations, n_panels=4, n_beta_panels=4, **PRIORS)
    shared = exact_posterior(
        environment.mdp, demonstrations._replace(demonstrator=None, demonstrator_names=None),
        n_panels=4, n_beta_panels=4, **PRIORS,
    )  # fmt: skip
    assert np.ndim(shared.rationality_mean) == 0
    # The careless demonstrator's beta is learnt below the careful one's.
    assert per_demonstrator.rationality_mean[0] < per_demonstrator.rationality_mean[1]
    assert per_demonstrator.log_evidence != shared.log_evidence


@pytest.mark.slow
@pytest.mark.parametrize("run", list(RUNS))
def test_one_beta_per_demonstrator_matches_the_exact_posterior(float64, run):
    environment = _grid(3, 3)
    demonstrations = two_demonstrators(environment)
    exact = exact_posterior(environment.mdp, demonstrations, n_panels=20, n_beta_panels=12, **PRIORS)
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
    beta = tree["posterior"]["beta"]
    assert beta.dims == ("chain", "draw", "demonstrator")
    assert beta.coords["demonstrator"].values.tolist() == list(NAMES)
    report = assert_close_to_exact(tree, exact, environment.grid_shape, extra_sites=("constraint_probability",))
    mcse = az.mcse(tree, var_names=["beta"])["beta"].values
    sampled = beta.mean(dim=("chain", "draw")).values
    report = f"{report}\nbeta sampled {sampled} exact {exact.rationality_mean} mcse {mcse}"
    assert np.all(np.abs(sampled - exact.rationality_mean) <= N_MCSE * mcse), report
