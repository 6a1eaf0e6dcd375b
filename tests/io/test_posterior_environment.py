"""The environment stored in a posterior (``constant_data``), rebuilt by :func:`bicrl.io.environment_of_posterior`."""

from __future__ import annotations

import numpy as np
import pytest

from bicrl.analysis.convert import samples_to_datatree
from bicrl.analysis.model_groups import constant_data_group
from bicrl.io import environment_of_posterior
from bicrl.model import gridworld


def _tree(environment):
    samples = {
        "constraints": np.zeros((1, 3, environment.mdp.n_states), np.int32),
        "penalty": np.full((1, 3), -2.0, np.float32),
    }
    tree = samples_to_datatree(samples, {"lp": np.zeros((1, 3))}, grid_shape=environment.grid_shape)
    tree["constant_data"] = constant_data_group(environment)
    return tree


def test_the_environment_round_trips(small_grid):
    rebuilt = environment_of_posterior(_tree(small_grid), "p.nc")
    for field in small_grid.mdp._fields:
        np.testing.assert_array_equal(
            np.asarray(getattr(rebuilt.mdp, field)), np.asarray(getattr(small_grid.mdp, field))
        )
    np.testing.assert_array_equal(rebuilt.start_states, small_grid.start_states)
    np.testing.assert_array_equal(rebuilt.true_constraints, small_grid.true_constraints)
    assert rebuilt.true_penalty == small_grid.true_penalty and rebuilt.grid_shape == (3, 3)


def test_an_environment_without_a_truth_has_none():
    environment = gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)])
    rebuilt = environment_of_posterior(_tree(environment), "p.nc")
    assert rebuilt.true_constraints is None and rebuilt.true_penalty is None


def _without(tree, name):
    tree["constant_data"] = tree["constant_data"].to_dataset().drop_vars(name)
    return tree


def _damage(tree, name, values):
    data = tree["constant_data"].to_dataset()
    tree["constant_data"] = data.assign({name: (data[name].dims, values) if np.ndim(values) else values})
    return tree


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda tree: tree.drop_nodes("constant_data"), r"^p.nc: constant_data: no such group"),
        (lambda tree: _without(tree, "gamma"), r"^p.nc: constant_data/gamma: no such variable"),
        (lambda tree: _damage(tree, "gamma", 1.5), r"^p.nc: constant_data/gamma: gamma must lie in \(0, 1\)"),
        (lambda tree: _damage(tree, "terminal", np.full(9, 3)), r"^p.nc: constant_data/terminal: must be 9 booleans"),
        (lambda tree: _damage(tree, "start_states", np.array([9])), r"^p.nc: constant_data/start_states: must be"),
        (lambda tree: _damage(tree, "true_penalty", 2.0), r"^p.nc: constant_data/true_penalty: must be one finite"),
        (
            lambda tree: _damage(tree, "next_state", np.full((9, 4, 3), 11)),
            r"^p.nc: constant_data/next_state: next_state holds id 11 out of range",
        ),
    ],
)
def test_a_damaged_environment_is_named(small_grid, change, message):
    with pytest.raises(ValueError, match=message):
        environment_of_posterior(change(_tree(small_grid)), "p.nc")
