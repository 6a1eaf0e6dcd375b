"""bicrl finds CliffWalking's cliff from Boltzmann demonstrations, the cliff unknown to the model (slow).

The measured claim (issue 17, with ``bicrl infer``'s defaults) is ``paper_figures/cliffwalking.py``;
this test runs the same model and kernel with fewer, shorter chains so that it stays near a minute.
"""

from __future__ import annotations

import gymnasium
import jax
import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl.analysis.convert import mcmc_to_datatree
from bicrl.analysis.summary import classification_metrics, posterior_mean_constraints, top_m_constraints
from bicrl.envs.cliff_walking import cliff_walking_environment
from bicrl.model import make_problem, simulate_boltzmann_demonstrations
from bicrl.samplers import make_run_settings
from bicrl.samplers.registry import run_sampler

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("float32")]


def test_the_cliff_is_the_top_k_of_the_posterior(rng_key):
    environment = cliff_walking_environment(gymnasium.make("CliffWalking-v1"), gamma=0.95)
    truth = environment.true_constraints
    key_demos, key_sampler = jax.random.split(rng_key)
    demonstrations = simulate_boltzmann_demonstrations(
        key_demos, environment.mdp, truth.astype(np.int32), environment.true_penalty, 1.0, 40, environment.start_states
    )
    # The demonstrator never falls: the data say only that the cliff is avoided, never what it costs.
    assert not np.any(truth[np.asarray(demonstrations.state)])
    problem = make_problem(
        environment.mdp,
        demonstrations,
        beta=1.0,
        penalty_prior=dist.Uniform(-30.0, 0.0),
        constraint_prior=dist.Beta(1.0, 9.0),
    )
    seed = int(jax.random.randint(key_sampler, (), 0, 2**31 - 1))
    mcmc = run_sampler("gibbs", problem, make_run_settings(num_samples=100, num_warmup=60, num_chains=2, seed=seed))
    mean = posterior_mean_constraints(mcmc_to_datatree(mcmc))
    metrics = classification_metrics(top_m_constraints(mean, int(truth.sum())), truth)
    assert metrics["tpr"] >= 0.9 and metrics["fpr"] <= 0.02, (metrics, mean.round(2))
    # Not just the ranking: the cliff is believed, the rest is not.
    assert mean[truth].min() > 0.8 and mean[~truth].max() < 0.2, mean.round(2)
