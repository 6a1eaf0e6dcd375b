"""Grid Walk and gibbs with a latent rationality against the exact posterior (float64, slow).

The 3 x 3 grid of the small-grid fixture, eight Boltzmann trajectories of rationality 1
(65 pairs), ``beta ~ LogNormal(0, 1)``, ``penalty ~ Uniform(-20, -2)`` and the default
hierarchical constraint prior: enumerated over all 2^9 constraint vectors, a penalty rule
and a rule on ``log(beta)`` (:func:`~bicrl.analysis.exact.exact_posterior`). Every
constraint marginal, E[penalty], E[p] and E[beta] of 4 chains within 4 MCSE of it.

Why the penalty stops at -2: with ``Uniform(-20, 0)`` the posterior has a small mode at a
penalty near 0 and a larger beta, which the chains visit too rarely (coordinate moves cross
a mode along the beta-penalty diagonal slowly; measured in benchmarks/README.md, "A latent
rationality"). This test checks the moves' stationary distribution, away from that mode.
"""

import numpyro.distributions as dist
import pytest

from bicrl.analysis.convert import mcmc_to_datatree
from bicrl.analysis.exact import exact_posterior
from bicrl.model import gridworld, make_problem
from bicrl.samplers.registry import run_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.problems import demonstrations_of_the_truth
from tests.samplers.test_kernels_exact import RANDOM_WALK, assert_close_to_exact

PRIORS = {"penalty_prior": dist.Uniform(-20.0, -2.0), "beta_prior": dist.LogNormal(0.0, 1.0)}
# (sampler, settings, kept draws per chain), as in test_kernels_exact.py.
RUNS = {"gibbs": ("gibbs", {}, 1500), "gridwalk": ("gridwalk", RANDOM_WALK, 8000)}


def _problem():
    environment = gridworld(
        3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9, true_constraints=[(1, 1)], true_penalty=-8.0
    )
    return environment, demonstrations_of_the_truth(environment, 8, seed=1, beta=1.0)


@pytest.mark.slow
@pytest.mark.parametrize("run", list(RUNS))
def test_latent_rationality_matches_the_exact_posterior(float64, run):
    environment, demonstrations = _problem()
    exact = exact_posterior(environment.mdp, demonstrations, n_panels=20, n_beta_panels=12, **PRIORS)
    name, settings, num_samples = RUNS[run]
    mcmc = run_sampler(
        name,
        make_problem(environment.mdp, demonstrations, **PRIORS),
        make_run_settings(num_samples=num_samples, num_chains=4, seed=1),
        init="prior",
        **settings,
    )
    tree = mcmc_to_datatree(mcmc, grid_shape=environment.grid_shape)
    assert tree["posterior"]["beta"].dims == ("chain", "draw")
    assert_close_to_exact(tree, exact, environment.grid_shape, extra_sites=("constraint_probability", "beta"))
