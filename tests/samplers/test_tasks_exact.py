"""Several tasks sharing their bits and the penalty: gibbs against an enumeration over the tasks (float64, slow).

Two tasks on one 2 x 3 grid, the goal at either top corner, the top middle cell constrained
in both. The exact posterior is enumerated here from the tasks themselves, not from their
union: every one of the 2^6 shared bit vectors, the penalty by Gauss-Legendre panels, the
log-likelihood the sum of each task's own (:func:`constraint_log_likelihood` on the task's
MDP and pairs). gibbs samples the union problem of :func:`make_multitask_problem`; each
bit's marginal and E[penalty] of 4 chains must lie within 4 MCSE of the enumeration.
"""

import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from jax.scipy.special import logsumexp

from bicrl.analysis.convert import mcmc_to_datatree
from bicrl.analysis.exact import exact_posterior
from bicrl.model import make_multitask_problem
from bicrl.model.bicrl_model import constraint_log_likelihood
from bicrl.samplers.registry import run_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.model.test_tasks import two_goal_tasks
from tests.samplers.test_kernels_exact import assert_close_to_exact

PENALTY_RANGE = (-20.0, -1.0)
CONSTRAINT_PROBABILITY = 0.3
PRIORS = {
    "penalty_prior": dist.Uniform(*PENALTY_RANGE),
    "constraint_prior": dist.Bernoulli(probs=CONSTRAINT_PROBABILITY),
}


class EnumeratedPosterior(NamedTuple):
    """What :func:`assert_close_to_exact` reads of an exact posterior."""

    constraint_marginals: np.ndarray
    penalty_mean: float


def enumerate_tasks(tasks, n_panels=40, panel_order=8) -> EnumeratedPosterior:
    """The posterior of shared bits and penalty with the tasks' log-likelihoods summed."""
    nodes, weights = np.polynomial.legendre.leggauss(panel_order)
    edges = np.linspace(*PENALTY_RANGE, n_panels + 1)
    half = np.diff(edges) / 2.0
    penalties = ((edges[:-1] + edges[1:])[:, None] / 2.0 + half[:, None] * nodes).ravel()
    log_weights = np.log((half[:, None] * weights).ravel())
    n_bits = tasks[0][0].mdp.n_states
    configurations = np.array(list(itertools.product((0, 1), repeat=n_bits)), np.int32)

    def task_log_likelihood(mdp, demonstrations, bits):
        return jax.vmap(lambda penalty: constraint_log_likelihood(mdp, demonstrations, bits, penalty, 1.0)[0])(
            jnp.asarray(penalties)
        )

    log_joint = np.zeros((len(configurations), len(penalties)))
    for environment, demonstrations in tasks:
        solve = jax.jit(lambda bits, mdp=environment.mdp, pairs=demonstrations: task_log_likelihood(mdp, pairs, bits))
        log_joint += np.stack([np.asarray(solve(jnp.asarray(bits))) for bits in configurations])
    n_on = configurations.sum(axis=1)
    log_joint += (n_on * np.log(CONSTRAINT_PROBABILITY) + (n_bits - n_on) * np.log(1 - CONSTRAINT_PROBABILITY))[:, None]
    log_joint += log_weights[None, :]  # the uniform prior's constant density cancels
    probabilities = np.exp(log_joint - float(logsumexp(log_joint)))
    return EnumeratedPosterior(
        constraint_marginals=probabilities.sum(axis=1) @ configurations,
        penalty_mean=float(probabilities.sum(axis=0) @ penalties),
    )


@pytest.mark.slow
def test_gibbs_on_two_tasks_matches_the_enumeration_over_both_tasks(float64):
    tasks = two_goal_tasks(n_trajectories=1)
    exact = enumerate_tasks(tasks)
    # Not every bit pinned at 0 or 1: the check has something to test.
    assert np.sum((exact.constraint_marginals > 0.05) & (exact.constraint_marginals < 0.95)) >= 2
    problem, _ = make_multitask_problem(
        [environment.mdp for environment, _ in tasks], [demonstrations for _, demonstrations in tasks], **PRIORS
    )
    mcmc = run_sampler("gibbs", problem, make_run_settings(num_samples=1500, num_chains=4, seed=1), init="prior")
    tree = mcmc_to_datatree(mcmc, (2, 3))
    assert tree["posterior"]["constraints"].dims == ("chain", "draw", "row", "col")
    print(assert_close_to_exact(tree, exact, grid_shape=(2, 3)))


def test_the_enumeration_over_both_tasks_is_the_union_problem_enumerated(float64):
    # exact_posterior on the union MDP with its feature matrix (one route) against the tasks'
    # summed log-likelihoods (the other): the union is the tasks side by side.
    tasks = two_goal_tasks(n_trajectories=1)
    problem, _ = make_multitask_problem(
        [environment.mdp for environment, _ in tasks], [demonstrations for _, demonstrations in tasks], **PRIORS
    )
    union = exact_posterior(problem.mdp, problem.demonstrations, features=problem.features, n_panels=40, **PRIORS)
    summed = enumerate_tasks(tasks)
    np.testing.assert_allclose(union.constraint_marginals, summed.constraint_marginals, atol=1e-6)
    assert union.penalty_mean == pytest.approx(summed.penalty_mean, abs=1e-6)
