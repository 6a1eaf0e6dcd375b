"""``exact_posteriors``: one likelihood table shared by several constraint priors, the same answers as one at a time."""

from __future__ import annotations

import jax
import numpy as np
import numpyro.distributions as dist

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
