"""Demonstrations with demonstrators: validation, the pytree, per-demonstrator counts, the likelihood
and the model's beta plate."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from numpyro import handlers

from bicrl.model import (
    DEMONSTRATOR_DIM,
    RATIONALITY_SITE,
    bicrl_model,
    gridworld,
    make_demonstrations,
    make_problem,
    validate_demonstrator_names,
)
from bicrl.model.likelihood import boltzmann_log_likelihood, n_demonstrators_of, pair_counts

STATE, ACTION, DEMONSTRATOR = [3, 2, 1, 3, 2], [0, 0, 2, 1, 0], [0, 0, 0, 1, 1]


@pytest.fixture
def environment():
    return gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)])


def _demonstrations(environment, **options):
    return make_demonstrations(
        STATE,
        ACTION,
        n_states=4,
        n_actions=environment.mdp.n_actions,
        demonstrator=options.pop("demonstrator", DEMONSTRATOR),
        demonstrator_names=options.pop("demonstrator_names", ("alice", "bob")),
        **options,
    )


def test_without_demonstrators_the_pytree_is_unchanged(environment):
    plain = make_demonstrations(STATE, ACTION, n_states=4, n_actions=environment.mdp.n_actions)
    assert plain.demonstrator is None and plain.n_demonstrators is None
    assert len(jax.tree.leaves(plain)) == 3


def test_names_travel_in_the_tree_structure_not_as_leaves(environment):
    demonstrations = _demonstrations(environment)
    assert demonstrations.n_demonstrators == 2
    assert len(jax.tree.leaves(demonstrations)) == 4  # the names are static
    through_jit = jax.jit(lambda d: d)(demonstrations)
    assert through_jit.demonstrator_names == ("alice", "bob")
    # Without a trajectory column each demonstrator's pairs are one trajectory.
    assert demonstrations.trajectory.tolist() == DEMONSTRATOR


@pytest.mark.parametrize(
    "options, match",
    [
        ({"demonstrator_names": ("alice", "")}, r"demonstrator_names\[1\] must be a non-empty string"),
        ({"demonstrator_names": ("alice", " bob")}, "without surrounding blanks"),
        ({"demonstrator_names": ("alice", "alice")}, "'alice' appears twice"),
        ({"demonstrator_names": "alice"}, "must be a sequence of strings"),
        ({"demonstrator": [0, 0, 0, 1, 2]}, r"demonstrator id 2 \(pair 4\) out of range \[0, 2\)"),
        ({"demonstrator": [0, 1]}, "demonstrator has 2 entries but state has 5"),
        ({"demonstrator_names": None}, "must be given together"),
        ({"trajectory": [0, 0, 0, 0, 1]}, "trajectory 0 holds pairs of demonstrators 'alice' \\(pair 0\\) and 'bob'"),
    ],
)
def test_bad_demonstrators_are_refused_by_name(environment, options, match):
    with pytest.raises(ValueError, match=match):
        _demonstrations(environment, **options)


def test_validate_demonstrator_names_refuses_non_strings():
    with pytest.raises(ValueError, match=r"demonstrator_names\[0\]"):
        validate_demonstrator_names([1])
    with pytest.raises(ValueError, match="at least one"):
        validate_demonstrator_names([])


def test_per_demonstrator_counts_sum_to_the_pooled_counts(environment):
    demonstrations = _demonstrations(environment)
    each = pair_counts(demonstrations, 4, environment.mdp.n_actions, by_demonstrator=True)
    pooled = pair_counts(demonstrations, 4, environment.mdp.n_actions)
    assert each.counts.shape == (2, 4, environment.mdp.n_actions)
    np.testing.assert_array_equal(each.counts.sum(axis=0), pooled.counts)
    assert n_demonstrators_of(each) == 2 and n_demonstrators_of(pooled) is None


def test_the_likelihood_is_the_sum_of_each_demonstrators_at_its_own_beta(environment, rng_key):
    demonstrations = _demonstrations(environment)
    q_values = jax.random.normal(rng_key, (4, environment.mdp.n_actions))
    betas = jnp.asarray([0.5, 2.0])
    counts = pair_counts(demonstrations, 4, environment.mdp.n_actions, by_demonstrator=True)
    expected = sum(
        boltzmann_log_likelihood(
            q_values, pair_counts(demonstrations, 4, 4)._replace(counts=counts.counts[index]), beta
        )
        for index, beta in enumerate(betas)
    )
    np.testing.assert_allclose(boltzmann_log_likelihood(q_values, counts, betas), expected, rtol=1e-6)
    # The pairs themselves give the same value as their counts.
    np.testing.assert_allclose(boltzmann_log_likelihood(q_values, demonstrations, betas), expected, rtol=1e-6)
    with pytest.raises(ValueError, match="beta has 3 entries but there are 2 demonstrators"):
        boltzmann_log_likelihood(q_values, counts, jnp.ones(3))


def test_a_fixed_beta_pools_the_demonstrators_exactly(environment):
    with_column = make_problem(environment.mdp, _demonstrations(environment), beta=2.0)
    without = make_problem(
        environment.mdp,
        make_demonstrations(STATE, ACTION, n_states=4, n_actions=environment.mdp.n_actions),
        beta=2.0,
    )
    np.testing.assert_array_equal(with_column.model_args()[1].counts, without.model_args()[1].counts)
    assert with_column.demonstrator_names is None


def test_a_beta_prior_gives_one_beta_per_demonstrator_in_a_plate(environment):
    problem = make_problem(environment.mdp, _demonstrations(environment), beta_prior=dist.LogNormal(0.0, 1.0))
    assert problem.demonstrator_names == ("alice", "bob")
    mdp, counts = problem.model_args()
    assert counts.counts.shape == (2, 4, environment.mdp.n_actions)
    trace = handlers.trace(handlers.seed(bicrl_model, 0)).get_trace(mdp, counts, **problem.model_kwargs())
    assert trace[RATIONALITY_SITE]["value"].shape == (2,)
    assert trace[DEMONSTRATOR_DIM]["type"] == "plate"


def test_one_named_demonstrator_keeps_the_demonstrator_dim(environment):
    demonstrations = _demonstrations(environment, demonstrator=[0] * 5, demonstrator_names=("alice",))
    problem = make_problem(environment.mdp, demonstrations, beta_prior=dist.LogNormal(0.0, 1.0))
    mdp, counts = problem.model_args()
    assert counts.counts.shape == (1, 4, environment.mdp.n_actions)
    trace = handlers.trace(handlers.seed(bicrl_model, 0)).get_trace(mdp, counts, **problem.model_kwargs())
    assert trace[RATIONALITY_SITE]["value"].shape == (1,)
