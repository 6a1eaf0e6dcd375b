"""The per-demonstrator beta moves of Grid Walk and gibbs: each demonstrator's beta moves on its own."""

import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl.model import gridworld, make_problem
from bicrl.samplers.registry import run_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.samplers.test_demonstrators_exact import two_demonstrators

PRIORS = {"penalty_prior": dist.Uniform(-10.0, -1.0), "beta_prior": dist.LogNormal(0.0, 1.0)}


# Compilation is most of each run (8-10 s): Grid Walk's also runs in tests/cli/test_cli_demonstrators.py.
@pytest.mark.parametrize("sampler, steps", [pytest.param("gridwalk", 300, marks=pytest.mark.slow), ("gibbs", 60)])
def test_each_demonstrators_beta_moves_and_some_moves_change_one_alone(sampler, steps):
    environment = gridworld(
        2, 2, goal=[(0, 0)], start=[(1, 1)], slip=0.1, gamma=0.9, true_constraints=[(0, 1)], true_penalty=-5.0
    )
    problem = make_problem(environment.mdp, two_demonstrators(environment, n_trajectories=3), **PRIORS)
    # A fixed warm-up (gibbs's default of the time the test was written), so that the draws do not follow the default:
    # with 4 moves per beta a sweep, a sweep in which only one beta changes is a matter of the draws.
    warmup = 200 if sampler == "gibbs" else 0
    settings = make_run_settings(num_samples=steps, num_warmup=warmup, num_chains=1, seed=3)
    mcmc = run_sampler(sampler, problem, settings, init="prior")
    beta = np.asarray(mcmc.get_samples()["beta"])
    assert beta.shape == (steps, 2) and np.all(beta > 0)
    changed = np.diff(beta, axis=0) != 0
    assert np.all(changed.any(axis=0)), "a demonstrator's beta never moved"
    # Separate accept tests: one beta changes while the other stays.
    assert np.any(changed[:, 0] != changed[:, 1])
