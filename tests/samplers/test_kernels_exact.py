"""Every registered kernel against exact posteriors by enumeration (float64, slow).

Each run: 4 chains from prior draws (the same points for every kernel, see the registry);
every constraint marginal and E[penalty] within 4 Monte Carlo standard errors (ArviZ ESS)
of the enumerated posterior. Problems: a 2 x 3 grid with a strong constraint signal
(marginal 0.88), a 3 x 3 grid with a weak one (two demonstrations, beta 0.5, a sparse
prior), and a 2 x 3 grid with a hierarchical Beta prior and a truncated-normal penalty.
A bit that never changes in any chain has no MCSE; it passes only if the exact
probability of its other value is small against the run's ESS. For a rarely-on bit the
sample variance underestimates the MCSE (a marginal of 0.002 seen 7 times in 12000
draws); the MCSE of a marginal is therefore at least ``sqrt(p (1 - p) / ESS)`` with the
*exact* marginal ``p`` and the bit's ArviZ ESS (see :func:`assert_close_to_exact`).
"""

import warnings

import arviz as az
import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl.analysis.convert import flat_constraints, mcmc_to_datatree
from bicrl.analysis.exact import exact_posterior
from bicrl.model import gridworld, make_problem
from bicrl.samplers.registry import run_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.problems import demonstrations_of_the_truth

N_MCSE = 4.0
# A bit stuck at one value passes if exact P(other value) * ESS <= this (a miss has chance e^-5).
STUCK_BUDGET = 5.0


def assert_close_to_exact(tree, exact, grid_shape=None, n_mcse=N_MCSE, extra_sites=()):
    """Marginals, E[penalty] (and E[p]) within ``n_mcse`` MCSE; stuck bits judged by the run's ESS."""
    with warnings.catch_warnings():
        # A bit that never moves has an undefined ESS (ArviZ warns); it is judged separately.
        warnings.simplefilter("ignore", RuntimeWarning)
        mcse = az.mcse(tree, var_names=["constraints", "penalty", *extra_sites])
        ess = az.ess(tree, var_names=["constraints", "penalty"])
    draws = flat_constraints(tree["posterior"]["constraints"].values, grid_shape)
    sampled = draws.mean(axis=(0, 1))
    moved = np.any(draws != draws[:1, :1], axis=(0, 1))
    bit_ess = flat_constraints(ess["constraints"].values, grid_shape)
    exact_sd = np.sqrt(exact.constraint_marginals * (1.0 - exact.constraint_marginals))
    with np.errstate(divide="ignore", invalid="ignore"):
        bit_mcse = np.fmax(flat_constraints(mcse["constraints"].values, grid_shape), exact_sd / np.sqrt(bit_ess))
    effective = float(np.min(bit_ess[moved])) if moved.any() else float(ess["penalty"])
    other_value = np.where(draws[0, 0] == 1, 1.0 - exact.constraint_marginals, exact.constraint_marginals)
    penalty = float(tree["posterior"]["penalty"].mean())
    report = (
        f"sampled {np.round(sampled, 4)}\nexact   {np.round(exact.constraint_marginals, 4)}\n"
        f"mcse    {np.round(bit_mcse, 4)}\nmoved   {moved}, ESS {effective:.0f}\n"
        f"penalty sampled {penalty:.4f} exact {exact.penalty_mean:.4f} mcse {float(mcse['penalty']):.4f}"
    )
    assert np.all(bit_mcse[moved] > 0), report
    assert np.all(np.abs(sampled - exact.constraint_marginals)[moved] <= n_mcse * bit_mcse[moved]), report
    assert np.all(other_value[~moved] * effective <= STUCK_BUDGET), report
    assert abs(penalty - exact.penalty_mean) <= n_mcse * float(mcse["penalty"]), report
    if "constraint_probability" in extra_sites:
        error = abs(float(tree["posterior"]["constraint_probability"].mean()) - exact.constraint_probability_mean)
        assert error <= n_mcse * float(mcse["constraint_probability"]), report
    if "beta" in extra_sites:
        sampled_beta = float(tree["posterior"]["beta"].mean())
        report += f"\nbeta sampled {sampled_beta:.4f} exact {exact.rationality_mean:.4f} mcse {float(mcse['beta']):.4f}"
        assert abs(sampled_beta - exact.rationality_mean) <= n_mcse * float(mcse["beta"]), report
    return report


def _strong():
    environment = gridworld(
        2, 3, goal=[(0, 0)], start=[(1, 2)], slip=0.2, gamma=0.9, true_constraints=[(0, 1)], true_penalty=-4.0
    )
    return (
        environment,
        demonstrations_of_the_truth(environment, 4, seed=1, beta=1.0),
        {"penalty_prior": dist.Uniform(-20.0, 0.0)},
    )


def _weak():
    environment = gridworld(
        3, 3, goal=[(0, 2)], start=[(2, 0)], slip=0.2, gamma=0.9, true_constraints=[(1, 1)], true_penalty=-4.0
    )
    priors = {"beta": 0.5, "penalty_prior": dist.Uniform(-15.0, 0.0), "constraint_prior": dist.Bernoulli(0.2)}
    return environment, demonstrations_of_the_truth(environment, 2, seed=2, beta=0.5), priors


def _hierarchical():
    environment = gridworld(
        2, 3, goal=[(0, 0)], start=[(1, 2)], slip=0.1, gamma=0.9, true_constraints=[(1, 1)], true_penalty=-5.0
    )
    priors = {"penalty_prior": dist.TruncatedNormal(-6.0, 4.0, high=0.0), "constraint_prior": dist.Beta(1.0, 3.0)}
    return environment, demonstrations_of_the_truth(environment, 4, seed=3, beta=1.0), priors


PROBLEMS = {"strong": _strong, "weak": _weak, "hierarchical": _hierarchical}

# (sampler, settings, kept draws per chain). Penalty moves are the random-walk kernels'
# slow direction: they get flip ratio 1 and wider steps, as in test_grid_walk_exact.py.
RANDOM_WALK = {"flip_ratio": 1.0, "step_size": 3.0}
KERNEL_RUNS = {
    "gibbs": ("gibbs", {}, 1500),
    "gridwalk": ("gridwalk", RANDOM_WALK, 8000),
    "informed": ("informed", RANDOM_WALK, 3000),
    "multiflip": ("multiflip", RANDOM_WALK, 3000),
    "tempered": ("tempered", {**RANDOM_WALK, "temperatures": (1.0, 0.3, 0.0)}, 5000),
    "dhmcgibbs": ("dhmcgibbs", {}, 1500),
    "dhmcgibbs-modified": ("dhmcgibbs", {"modified": True}, 1500),
    "mixedhmc": ("mixedhmc", {}, 1500),
}


def _check(problem, run, seed=1):
    environment, demonstrations, priors = PROBLEMS[problem]()
    name, settings, num_samples = KERNEL_RUNS[run]
    beta = priors.pop("beta", 1.0)
    exact = exact_posterior(environment.mdp, demonstrations, beta=beta, **priors)
    mcmc = run_sampler(
        name,
        make_problem(environment.mdp, demonstrations, beta=beta, **priors),
        make_run_settings(num_samples=num_samples, num_chains=4, seed=seed),
        init="prior",
        **settings,
    )
    tree = mcmc_to_datatree(mcmc, grid_shape=environment.grid_shape)
    extra = ("constraint_probability",) if isinstance(priors.get("constraint_prior"), dist.Beta) else ()
    return assert_close_to_exact(tree, exact, environment.grid_shape, extra_sites=extra)


@pytest.mark.slow
@pytest.mark.parametrize("run", list(KERNEL_RUNS))
@pytest.mark.parametrize("problem", ["strong", "weak"])
def test_kernel_reproduces_the_exact_posterior(float64, problem, run):
    _check(problem, run)


@pytest.mark.slow
@pytest.mark.parametrize("run", ["gibbs", "informed", "multiflip", "tempered", "dhmcgibbs", "mixedhmc"])
def test_kernel_with_a_hierarchical_prior(float64, run):
    _check("hierarchical", run)
