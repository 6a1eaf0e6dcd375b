"""Feature constraints in the model layer: the state map, the checks, make_problem, the predictive map."""

import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl.model import gridworld, make_demonstrations, make_problem
from bicrl.model.features import (
    posterior_predictive_constraints,
    state_constraints,
    validate_feature_names,
    validate_features,
)

FEATURES = np.array([[1, 0], [0, 1], [1, 1], [0, 0]])


def _problem_parts():
    environment = gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)])
    demonstrations = make_demonstrations([3, 2, 1], [0, 0, 2], n_states=4, n_actions=environment.mdp.n_actions)
    return environment.mdp, demonstrations


def test_a_state_is_constrained_when_any_of_its_constrained_features_is_present():
    assert state_constraints(FEATURES, jnp.array([1, 0])).tolist() == [1, 0, 1, 0]
    assert state_constraints(FEATURES, jnp.array([0, 1])).tolist() == [0, 1, 1, 0]
    assert state_constraints(FEATURES, jnp.array([[1, 1], [0, 0]])).tolist() == [[1, 1, 1, 0], [0, 0, 0, 0]]


def test_the_predictive_map_is_the_mean_over_draws():
    draws = np.array([[1, 0], [0, 1], [0, 0], [1, 1]])
    np.testing.assert_array_equal(posterior_predictive_constraints(FEATURES, draws), [0.5, 0.5, 0.75, 0.0])


@pytest.mark.parametrize(
    ("features", "match"),
    [
        (np.ones((3, 2)), r"shape \(4, K\)"),
        (np.ones(4), r"shape \(4, K\)"),
        (np.ones((4, 0)), r"shape \(4, K\)"),
        (np.full((4, 2), 0.5), "entries must be 0 or 1, got 0.5"),
        ([[0, 1], [1]], "numeric 4 x K matrix"),
    ],
)
def test_bad_features_are_refused(features, match):
    with pytest.raises(ValueError, match=match):
        validate_features(features, 4)


@pytest.mark.parametrize("names", ["ab", ["a"], ["a", "a"], ["a", ""], ["a", 1]])
def test_bad_feature_names_are_refused(names):
    with pytest.raises(ValueError, match="feature_names"):
        validate_feature_names(names, 2)


def test_make_problem_passes_features_to_the_model_and_names_them():
    mdp, demonstrations = _problem_parts()
    problem = make_problem(mdp, demonstrations, features=FEATURES)
    assert problem.feature_names == ("0", "1")
    assert problem.model_kwargs()["features"].shape == (4, 2)
    # Without features the model's arguments are exactly what they were.
    assert make_problem(mdp, demonstrations).model_kwargs() == {"beta": 1.0}


def test_make_problem_refuses_a_per_state_bernoulli_and_names_without_features():
    mdp, demonstrations = _problem_parts()
    with pytest.raises(ValueError, match=r"constraint_prior: with features.*\(2,\)"):
        make_problem(mdp, demonstrations, features=FEATURES, constraint_prior=dist.Bernoulli(jnp.full(4, 0.1)))
    with pytest.raises(ValueError, match="feature_names given without features"):
        make_problem(mdp, demonstrations, feature_names=["a", "b"])
    assert make_problem(mdp, demonstrations, features=FEATURES, constraint_prior=dist.Bernoulli(jnp.full(2, 0.1)))
