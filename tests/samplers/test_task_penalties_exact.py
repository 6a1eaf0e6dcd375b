"""Per-task penalties under a hierarchical prior: gibbs against an enumeration (float64, slow).

Two tasks on one 2 x 3 grid, the goal at either top corner, the top middle cell constrained
in both, with different true penalties. Given the bits ``C`` and the hyperparameters
``(mu, s)`` the tasks' penalties are independent, so the exact posterior is

    P(C, mu, s) ∝ p(C) p(mu) p(s) prod_t ∫ TN(r_t; mu, s, high=0) L_t(C, r_t) dr_t,

enumerated over the 2^6 bit vectors, with ``r_t`` on Gauss-Legendre panels and ``(mu, s)`` on
a Gauss-Legendre grid; ``L_t`` is each task's own likelihood (its MDP and pairs alone).
gibbs samples the union problem; every bit's marginal, every task's E[penalty] and
E[penalty_location] of 4 chains must lie within 4 MCSE of the enumeration.
"""

import itertools
import warnings
from typing import NamedTuple

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from jax.scipy.special import logsumexp
from scipy import stats

from bicrl.analysis.convert import mcmc_to_datatree
from bicrl.model import gridworld, make_multitask_problem, simulate_boltzmann_demonstrations
from bicrl.model.bicrl_model import constraint_log_likelihood
from bicrl.samplers.registry import run_sampler
from bicrl.samplers.run_settings import make_run_settings

LOCATION_RANGE = (-20.0, -1.0)
SPREAD_RANGE = (1.0, 8.0)
CONSTRAINT_PROBABILITY = 0.3
PRIORS = {
    "penalty_prior": dist.Uniform(*LOCATION_RANGE),
    "penalty_spread_prior": dist.Uniform(*SPREAD_RANGE),
    "constraint_prior": dist.Bernoulli(probs=CONSTRAINT_PROBABILITY),
}
# Far enough below the location's range that a task prior's mass below it is negligible
# (mu = -20, s = 8: 5 sd).
PENALTY_FLOOR = -60.0
N_MCSE = 4.0


class HierarchicalPosterior(NamedTuple):
    constraint_marginals: np.ndarray  # (6,)
    penalty_means: np.ndarray  # (T,)
    location_mean: float


def tasks_with_two_penalties(n_trajectories=2):
    """The two goals of the shared grid, the top middle cell constrained, penalties -2 and -12."""
    tasks = []
    for seed, (goal, start, penalty) in enumerate((((0, 0), (1, 2), -2.0), ((0, 2), (1, 0), -12.0))):
        environment = gridworld(
            2, 3, goal=[goal], start=[start], slip=0.1, gamma=0.9, true_constraints=[(0, 1)], true_penalty=penalty
        )
        demonstrations = simulate_boltzmann_demonstrations(
            jax.random.key(seed),
            environment.mdp,
            environment.true_constraints.astype(np.int32),
            penalty,
            1.0,
            n_trajectories,
            environment.start_states,
        )
        tasks.append((environment, demonstrations))
    return tasks


def _legendre(low, high, n_panels, order=8):
    nodes, weights = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(low, high, n_panels + 1)
    half = np.diff(edges) / 2.0
    points = ((edges[:-1] + edges[1:])[:, None] / 2.0 + half[:, None] * nodes).ravel()
    return points, (half[:, None] * weights).ravel()


def enumerate_hierarchical(tasks) -> HierarchicalPosterior:
    penalties, penalty_weights = _legendre(PENALTY_FLOOR, 0.0, 120)
    locations, location_weights = _legendre(*LOCATION_RANGE, 10)
    spreads, spread_weights = _legendre(*SPREAD_RANGE, 10)
    n_bits = tasks[0][0].mdp.n_states
    configurations = np.array(list(itertools.product((0, 1), repeat=n_bits)), np.int32)
    # TN(r; mu, s, high=0) at every (mu, s, r), times the r quadrature weights: (M * N, R).
    mu, s = np.meshgrid(locations, spreads, indexing="ij")
    loc, scale = mu.ravel()[:, None], s.ravel()[:, None]
    density = stats.truncnorm.pdf(penalties[None, :], -np.inf, (0.0 - loc) / scale, loc, scale)
    weighted = density * penalty_weights[None, :]
    # The hyperparameters' uniform priors are constants: only the quadrature weights remain.
    log_hyper = np.log(location_weights[:, None] * spread_weights[None, :]).ravel()
    n_on = configurations.sum(axis=1)
    log_joint = n_on * np.log(CONSTRAINT_PROBABILITY) + (n_bits - n_on) * np.log(1 - CONSTRAINT_PROBABILITY)
    log_joint = log_joint[:, None] + log_hyper[None, :]  # (configurations, M * N)
    conditional_means = []
    for environment, demonstrations in tasks:

        def solve(bits, mdp=environment.mdp, pairs=demonstrations):
            return jax.vmap(lambda penalty: constraint_log_likelihood(mdp, pairs, bits, penalty, 1.0)[0])(
                jnp.asarray(penalties)
            )

        solve = jax.jit(solve)
        log_likelihood = np.stack([np.asarray(solve(jnp.asarray(bits))) for bits in configurations])  # (2^S, R)
        peak = log_likelihood.max(axis=1, keepdims=True)
        scaled = np.exp(log_likelihood - peak)
        integral = scaled @ weighted.T  # (2^S, M * N): ∫ TN L_t dr, up to exp(peak)
        log_joint += np.log(integral) + peak
        conditional_means.append(((scaled * penalties[None, :]) @ weighted.T) / integral)
    probabilities = np.exp(log_joint - float(logsumexp(log_joint)))
    return HierarchicalPosterior(
        constraint_marginals=probabilities.sum(axis=1) @ configurations,
        penalty_means=np.array([float(np.sum(probabilities * means)) for means in conditional_means]),
        location_mean=float(probabilities.sum(axis=0) @ mu.ravel()),
    )


@pytest.mark.slow
def test_gibbs_with_task_penalties_matches_the_enumeration(float64):
    tasks = tasks_with_two_penalties()
    exact = enumerate_hierarchical(tasks)
    assert np.sum((exact.constraint_marginals > 0.05) & (exact.constraint_marginals < 0.95)) >= 2
    # The tasks' penalties differ in the posterior: the test has something per task to check.
    assert abs(exact.penalty_means[0] - exact.penalty_means[1]) > 1.0
    problem, _ = make_multitask_problem(
        [environment.mdp for environment, _ in tasks],
        [demonstrations for _, demonstrations in tasks],
        task_penalties="hierarchical",
        **PRIORS,
    )
    mcmc = run_sampler("gibbs", problem, make_run_settings(num_samples=2000, num_chains=4, seed=3), init="prior")
    tree = mcmc_to_datatree(mcmc, (2, 3), task_names=problem.task_names)
    posterior = tree["posterior"]
    assert posterior["penalty"].dims == ("chain", "draw", "task")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a bit that never moves has no ESS
        mcse = az.mcse(tree, var_names=["constraints", "penalty", "penalty_location"])
    sampled_bits = posterior["constraints"].values.reshape(4, -1, 6).mean(axis=(0, 1))
    bit_mcse = mcse["constraints"].values.reshape(6)
    bit_z = np.abs(sampled_bits - exact.constraint_marginals) / bit_mcse
    penalty_z = np.abs(posterior["penalty"].values.mean(axis=(0, 1)) - exact.penalty_means) / mcse["penalty"].values
    location_z = abs(float(posterior["penalty_location"].mean()) - exact.location_mean) / float(
        mcse["penalty_location"]
    )
    report = (
        f"bits sampled {np.round(sampled_bits, 4)} exact {np.round(exact.constraint_marginals, 4)} "
        f"z {np.round(bit_z, 2)}\n"
        f"penalties sampled {np.round(posterior['penalty'].values.mean(axis=(0, 1)), 3)} "
        f"exact {np.round(exact.penalty_means, 3)} z {np.round(penalty_z, 2)}\n"
        f"location sampled {float(posterior['penalty_location'].mean()):.3f} exact {exact.location_mean:.3f} "
        f"z {location_z:.2f}"
    )
    print(report)
    moved = np.isfinite(bit_z)
    assert np.all(bit_z[moved] <= N_MCSE), report
    assert np.all(penalty_z <= N_MCSE), report
    assert location_z <= N_MCSE, report
