"""ENV.json's feature keys on the gridworld and tabular types (bicrl.io.environment_features)."""

import numpy as np
import pytest

from bicrl.io import environment_from_spec

TABULAR = {
    "type": "tabular",
    # Two states, one action: 0 -> 1, 1 terminal.
    "transitions": [[[0.0, 1.0]], [[0.0, 1.0]]],
    "rewards": [-1.0, 2.0],
    "terminal": [1],
    "start": [0],
    "gamma": 0.9,
}
GRID = {"type": "gridworld", "rows": 1, "cols": 2, "goal": [[0, 0]], "start": [[0, 1]]}


def test_a_tabular_environment_constrains_the_features_true_constraints_names():
    spec = {
        **TABULAR,
        "features": [[1, 0], [1, 1]],
        "feature_names": ["road", "water"],
        "constraint_on": "feature",
        "true_constraints": ["water"],
    }
    environment = environment_from_spec(spec, "ENV.json")
    assert environment.constrains_features and environment.feature_names == ("road", "water")
    assert environment.true_features.tolist() == [False, True]
    assert environment.true_constraints.tolist() == [False, True]
    assert environment.features.dtype == np.int32


def test_features_with_state_constraints_keep_true_constraints_as_cells():
    spec = {**GRID, "features": [[1], [0]], "true_constraints": [[0, 1]]}
    environment = environment_from_spec(spec, "ENV.json")
    assert not environment.constrains_features and environment.feature_names == ("0",)
    assert environment.true_constraints.tolist() == [False, True] and environment.true_features is None


def test_without_features_the_environment_is_as_before():
    environment = environment_from_spec(GRID, "ENV.json")
    assert environment.features is None and environment.constraint_on == "state"


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        ({"feature_names": ["a"]}, "ENV.json: feature_names: given without features"),
        ({"constraint_on": "feature"}, 'ENV.json: constraint_on: "feature" needs a "features" matrix'),
        ({"constraint_on": 1}, "ENV.json: constraint_on: must be one of state, feature"),
        ({"features": [[1, 0]]}, "ENV.json: features: matrix must have shape (2, K)"),
        ({"features": [[1, 0], [0, -1]]}, "ENV.json: features: matrix entries must be 0 or 1, got -1"),
        ({"features": [[1, 0], [0]]}, "ENV.json: features: matrix must be a numeric 2 x K matrix"),
    ],
)
def test_bad_feature_keys_name_the_file_and_key(change, fragment):
    with pytest.raises(ValueError) as raised:
        environment_from_spec({**TABULAR, **change}, "ENV.json")
    assert str(raised.value).startswith(fragment), str(raised.value)
    assert "\n" not in str(raised.value)
