import math

import jax.numpy as jnp
import numpy as np
import pytest

from bicrl.model import Demonstrations, boltzmann_log_likelihood, boltzmann_policy


def test_against_hand_computation(float64):
    q_values = jnp.array([[1.0, 2.0, 0.0], [-3.0, -3.0, -1.0]])
    demonstrations = Demonstrations(
        state=jnp.array([0, 1, 0]), action=jnp.array([1, 2, 0]), trajectory=jnp.array([0, 0, 1])
    )
    beta = 0.7

    def log_prob(state, action):
        logits = [beta * q for q in np.asarray(q_values[state])]
        return logits[action] - math.log(sum(math.exp(value) for value in logits))

    expected = log_prob(0, 1) + log_prob(1, 2) + log_prob(0, 0)
    assert float(boltzmann_log_likelihood(q_values, demonstrations, beta)) == pytest.approx(expected, rel=1e-12)


def test_policy_rows_sum_to_one_and_large_values_stay_finite():
    q_values = jnp.array([[1e4, -1e4, 0.0], [0.0, 0.0, 0.0]])
    policy = boltzmann_policy(q_values, 1e3)
    np.testing.assert_allclose(np.asarray(policy.sum(axis=1)), 1.0, atol=1e-6)
    demonstrations = Demonstrations(state=jnp.array([0]), action=jnp.array([1]), trajectory=jnp.array([0]))
    value = float(boltzmann_log_likelihood(q_values, demonstrations, 1e3))
    assert np.isfinite(value) and value < -1e6
