"""Unit properties of the replica-exchange kernel: the swap rule, the ladder, the state invariants.

Against exact posteriors: test_kernels_exact.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from numpyro.infer.util import log_density

from bicrl.model import bicrl_model, make_demonstrations, mdp_from_dense
from bicrl.model.bicrl_model import constraint_log_likelihood
from bicrl.samplers import GridWalk
from bicrl.samplers.tempered import (
    DEFAULT_TEMPERATURES,
    ReplicaExchange,
    swap_log_acceptance,
    swap_permutation,
    validate_temperatures,
)


@pytest.fixture
def three_states(float64):
    transitions = np.array(
        [
            [[0.1, 0.8, 0.1], [0.6, 0.1, 0.3]],
            [[0.2, 0.1, 0.7], [0.5, 0.4, 0.1]],
            [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]],
        ]
    )
    mdp = mdp_from_dense(transitions, np.array([-1.0, -1.0, 2.0]), [2], 0.9)
    demonstrations = make_demonstrations([0, 1, 0, 1, 0], [0, 0, 1, 0, 0], None, n_states=3, n_actions=2)
    return (mdp, demonstrations), {"beta": 1.0, "penalty_prior": dist.Uniform(-10.0, 0.0)}


def test_swap_acceptance_is_the_tempered_likelihood_ratio():
    temperatures = jnp.array([1.0, 0.5, 0.2, 0.0])
    log_likelihoods = jnp.array([-10.0, -4.0, -30.0, -20.0])
    expected = [
        min(0.0, (1.0 - 0.5) * (-4.0 + 10.0)),  # the hotter replica's state explains the data better: always swap
        min(0.0, (0.5 - 0.2) * (-30.0 + 4.0)),
        min(0.0, (0.2 - 0.0) * (-20.0 + 30.0)),
    ]
    np.testing.assert_allclose(np.asarray(swap_log_acceptance(temperatures, log_likelihoods)), expected)
    assert float(swap_log_acceptance(temperatures, log_likelihoods)[0]) == 0.0


def test_swap_acceptance_satisfies_detailed_balance_of_the_product_target():
    # pi_k(x) ∝ prior(x) L(x)^t_k; swapping states a, b between replicas k, k+1 must balance.
    rng = np.random.default_rng(0)
    for _ in range(20):
        t_k, t_next = np.sort(rng.uniform(0, 1, 2))[::-1]
        log_prior_a, log_prior_b, log_lik_a, log_lik_b = rng.normal(0, 5, 4)

        forward = float(swap_log_acceptance(jnp.array([t_k, t_next]), jnp.array([log_lik_a, log_lik_b]))[0])
        backward = float(swap_log_acceptance(jnp.array([t_k, t_next]), jnp.array([log_lik_b, log_lik_a]))[0])
        # log of pi_k(first) pi_{k+1}(second), before and after the exchange.
        before = log_prior_a + t_k * log_lik_a + log_prior_b + t_next * log_lik_b
        after = log_prior_b + t_k * log_lik_b + log_prior_a + t_next * log_lik_a
        np.testing.assert_allclose(before + forward, after + backward, atol=1e-9)


def test_a_nan_likelihood_is_never_swapped():
    log_swap = swap_log_acceptance(jnp.array([1.0, 0.0]), jnp.array([-1.0, jnp.nan]))
    assert np.isneginf(float(log_swap[0]))


def test_swap_permutation_exchanges_accepted_disjoint_pairs():
    np.testing.assert_array_equal(np.asarray(swap_permutation(jnp.array([True, False, True, False]))), [1, 0, 3, 2, 4])
    np.testing.assert_array_equal(np.asarray(swap_permutation(jnp.array([False, True, False]))), [0, 2, 1, 3])
    np.testing.assert_array_equal(np.asarray(swap_permutation(jnp.array([False]))), [0, 1])


@pytest.mark.parametrize(
    ("temperatures", "match"),
    [
        ((1.0,), "at least two"),
        ((0.9, 0.5), "start at 1"),
        ((1.0, 0.5, 0.5), "strictly decreasing"),
        ((1.0, 0.2, 0.4), "strictly decreasing"),
        ((1.0, -0.1), ">= 0"),
        ((1.0, float("nan")), "finite"),
        ("hot", "sequence of numbers"),
    ],
)
def test_bad_ladders_are_refused(temperatures, match):
    with pytest.raises(ValueError, match=match):
        validate_temperatures(temperatures)
    with pytest.raises(ValueError, match="temperatures"):
        ReplicaExchange(temperatures=temperatures)


def test_the_default_ladder_is_valid():
    assert validate_temperatures(DEFAULT_TEMPERATURES) == DEFAULT_TEMPERATURES


@pytest.mark.parametrize(
    ("options", "match"),
    [({"flip_ratio": -1.0}, "flip_ratio"), ({"step_size": 0.0}, "step_size"), ({"init": "x"}, "init")],
)
def test_bad_settings_are_refused(options, match):
    with pytest.raises(ValueError, match=match):
        ReplicaExchange(**options)


# A long compile-bound case: in the slow run, which CI runs too (benchmarks/README.md, "Wall time of the test suite").
@pytest.mark.slow
def test_replicas_keep_their_parts_consistent_and_the_cold_replica_is_the_sample(three_states):
    args, kwargs = three_states
    mdp, demonstrations = args
    kernel = ReplicaExchange(temperatures=(1.0, 0.4, 0.0), flip_ratio=1.0, step_size=2.0, init="prior")
    keys = jax.random.split(jax.random.key(5), 2)
    state = kernel.init(keys, 0, None, args, kwargs)
    # Every replica starts where Grid Walk starts for the same key.
    start = GridWalk(init="prior").init(keys, 0, None, args, kwargs)
    for replica in range(3):
        np.testing.assert_array_equal(
            np.asarray(state.replica_z["constraints"][:, replica]), np.asarray(start.z["constraints"])
        )
    state = jax.jit(lambda s: jax.lax.fori_loop(0, 30, lambda i, s: kernel.sample(s, args, kwargs), s))(state)
    # Even and odd pairs alternate: after 30 steps each of the 2 pairs was offered 15 times.
    np.testing.assert_array_equal(np.asarray(state.swaps.proposals), [[15, 15], [15, 15]])
    assert int(state.swaps.accepts.sum()) > 0
    for chain in range(2):
        z = jax.tree.map(lambda leaf, c=chain: leaf[c], state.z)
        for name in ("constraints", "penalty"):
            np.testing.assert_array_equal(np.asarray(z[name]), np.asarray(state.replica_z[name][chain, 0]))
        log_joint = float(log_density(bicrl_model, args, kwargs, z)[0])
        np.testing.assert_allclose(float(state.potential_energy[chain]), -log_joint, rtol=1e-8)
        for replica in range(3):
            constraints = state.replica_z["constraints"][chain, replica]
            penalty = state.replica_z["penalty"][chain, replica]
            expected = constraint_log_likelihood(mdp, demonstrations, constraints, penalty, 1.0)[0]
            np.testing.assert_allclose(float(state.replica_log_likelihood[chain, replica]), float(expected), rtol=1e-7)
        assert float(state.map_estimate.potential_energy[chain]) <= float(state.potential_energy[chain])


def test_penalty_proposal_is_grid_walks_step_or_an_independent_prior_draw():
    from bicrl.samplers.density import propose_penalty

    prior = dist.Uniform(-10.0, 0.0)
    penalty = jnp.full(2000, -3.0)
    key = jax.random.key(4)
    walked, correction = propose_penalty(key, penalty, 2.0, 0.0, prior)
    np.testing.assert_array_equal(np.asarray(walked), np.asarray(penalty + 2.0 * jax.random.normal(key, (2000,))))
    assert not np.any(np.asarray(correction))
    proposal, correction = propose_penalty(key, penalty, 2.0, 0.3, prior)
    jumped = np.asarray(correction) != 0.0
    inside = (np.asarray(proposal) > -10.0) & (np.asarray(proposal) < 0.0)
    # A Uniform prior has equal density everywhere inside: its draws carry no correction, so
    # compare with a prior whose density varies.
    assert inside.mean() > 0.3 and not jumped.any()
    prior = dist.TruncatedNormal(-5.0, 2.0, high=0.0)
    proposal, correction = propose_penalty(key, penalty, 2.0, 0.3, prior)
    jumped = np.asarray(correction) != 0.0
    assert 0.25 < jumped.mean() < 0.35
    proposal = np.asarray(proposal)
    drawn = proposal[jumped]
    expected = np.asarray(prior.log_prob(penalty[jumped]) - prior.log_prob(drawn))
    np.testing.assert_allclose(np.asarray(correction)[jumped], expected, rtol=1e-6)
    assert np.all(np.asarray(proposal)[jumped] <= 0.0)
