"""LeanBeta is NumPyro's Beta with a smaller log_prob program, and the model samples from it."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from numpyro import handlers

from bicrl.model import bicrl_model, gridworld, make_demonstrations
from bicrl.model.lean_beta import LeanBeta, lean_beta


@pytest.mark.parametrize(("a", "b"), [(1.0, 9.0), (0.5, 0.5), (2.0, 3.5)])
def test_log_prob_is_numpyros_inside_the_interval_and_agrees_at_its_ends(a, b, float64):
    inside = jnp.linspace(1e-6, 1.0 - 1e-6, 101)
    np.testing.assert_array_equal(LeanBeta(a, b).log_prob(inside), dist.Beta(a, b).log_prob(inside))
    ends = jnp.array([0.0, 1.0])
    np.testing.assert_allclose(LeanBeta(a, b).log_prob(ends), dist.Beta(a, b).log_prob(ends), rtol=1e-12)


def test_its_program_is_smaller_than_numpyros():
    def lines(prior):
        return len(jax.jit(lambda p: prior.log_prob(p)).lower(0.3).as_text().splitlines())

    assert lines(LeanBeta(1.0, 9.0)) * 5 < lines(dist.Beta(1.0, 9.0))


def test_the_model_samples_the_share_from_it_with_the_users_concentrations():
    environment = gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)], slip=0.1, gamma=0.9)
    demonstrations = make_demonstrations([3], [0], None, n_states=4, n_actions=4)
    prior = dist.Beta(2.0, 7.0)
    trace = handlers.trace(handlers.seed(bicrl_model, jax.random.key(0))).get_trace(
        environment.mdp, demonstrations, constraint_prior=prior
    )
    site = trace["constraint_probability"]["fn"]
    assert isinstance(site, LeanBeta) and isinstance(site, dist.Beta)
    assert (float(site.concentration1), float(site.concentration0)) == (2.0, 7.0)
    assert lean_beta(site) is site
