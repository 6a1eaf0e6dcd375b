import math

import jax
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


def test_pair_counts_give_the_same_likelihood_bit_for_bit():
    from bicrl.model.likelihood import PairCounts, pair_counts, state_action_counts

    rng = np.random.default_rng(3)
    q_values = jnp.asarray(rng.normal(size=(7, 4)), jnp.float32)
    demonstrations = Demonstrations(
        state=jnp.asarray(rng.integers(0, 7, 50), jnp.int32),
        action=jnp.asarray(rng.integers(0, 4, 50), jnp.int32),
        trajectory=jnp.zeros(50, jnp.int32),
    )
    counts = pair_counts(demonstrations, 7, 4)
    assert isinstance(counts, PairCounts) and counts.counts.shape == (7, 4) and float(counts.counts.sum()) == 50
    np.testing.assert_array_equal(state_action_counts(counts, 7, 4), state_action_counts(demonstrations, 7, 4))
    by_pairs = jax.jit(boltzmann_log_likelihood)(q_values, demonstrations, 1.5)
    by_counts = jax.jit(boltzmann_log_likelihood)(q_values, counts, 1.5)
    assert np.asarray(by_pairs).tobytes() == np.asarray(by_counts).tobytes()


def test_samplers_get_counts_whose_shape_does_not_depend_on_the_data_length(small_grid, monkeypatch):
    # The compiled programs' shapes are the MDP's, so that one compilation (and one
    # persistent-cache entry) serves every data set on it.
    from bicrl.model import make_problem, simulate_boltzmann_demonstrations
    from bicrl.samplers import registry
    from bicrl.samplers.run_settings import make_run_settings
    from tests.hostile_helpers import StubKernel, StubReachedError

    received = []

    class RecordingStub(StubKernel):
        """Stops the run at the kernel's init, after recording the model arguments it was given."""

        def init(self, rng_key, num_warmup, init_params, model_args, model_kwargs):
            received.append(model_args[1])
            raise StubReachedError

    monkeypatch.setattr(registry, "build_kernel", lambda name, model=None, **settings: RecordingStub())
    truth = np.asarray(small_grid.true_constraints, np.int32)
    lengths = []
    for n_trajectories in (3, 7):
        demos = simulate_boltzmann_demonstrations(
            jax.random.key(n_trajectories), small_grid.mdp, truth, -8.0, 1.0, n_trajectories, small_grid.start_states
        )
        lengths.append(int(demos.state.shape[0]))
        with pytest.raises(StubReachedError):
            registry.run_sampler("gridwalk", make_problem(small_grid.mdp, demos), make_run_settings(num_samples=5))
    assert lengths[0] != lengths[1]
    shape = (small_grid.mdp.n_states, small_grid.mdp.n_actions)
    assert [(type(a).__name__, a.counts.shape) for a in received] == [("PairCounts", shape)] * 2
    assert [float(a.counts.sum()) for a in received] == lengths
