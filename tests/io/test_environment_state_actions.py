"""ENV.json's ``constraint_on: "state_action"`` on the gridworld and tabular types."""

import pytest

from bicrl.io import environment_from_spec
from bicrl.io.environment_state_actions import GRID_ACTION_NAMES
from bicrl.model.gridworld import ACTION_NAMES
from tests.io.test_environment_features import GRID, TABULAR

STATE_ACTION_GRID = {**GRID, "constraint_on": "state_action", "true_constraints": [[0, 1, "left"], [0, 0, "up"]]}


def test_the_reader_names_the_gridworld_actions_in_their_id_order():
    assert GRID_ACTION_NAMES == ACTION_NAMES


def test_a_gridworld_reads_true_constraints_as_row_col_action_triples():
    environment = environment_from_spec(STATE_ACTION_GRID, "ENV.json")
    assert environment.constrains_state_actions and environment.true_constraints is None
    # State 1 = (0, 1), action 2 = left; state 0 = (0, 0), action 0 = up.
    assert environment.true_state_actions.tolist() == [[True, False, False, False], [False, False, True, False]]


def test_a_tabular_environment_reads_true_constraints_as_state_action_pairs():
    spec = {**TABULAR, "constraint_on": "state_action", "true_constraints": [[1, 0]]}
    environment = environment_from_spec(spec, "ENV.json")
    assert environment.constrains_state_actions
    assert environment.true_state_actions.tolist() == [[False], [True]]


def test_without_true_constraints_the_truth_is_unknown():
    spec = {**GRID, "constraint_on": "state_action"}
    environment = environment_from_spec(spec, "ENV.json")
    assert environment.constrains_state_actions and environment.true_state_actions is None


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [
        (
            {**STATE_ACTION_GRID, "true_constraints": [[0, 1]]},
            'ENV.json: true_constraints: with constraint_on state_action, must list [row, col, "action"] triples',
        ),
        ({**STATE_ACTION_GRID, "true_constraints": [[0, 2, "up"]]}, "ENV.json: true_constraints: cell [0, 2] is off"),
        (
            {**STATE_ACTION_GRID, "true_constraints": [[0, 1, "north"]]},
            "ENV.json: true_constraints: unknown action 'north' (actions: up, down, left, right)",
        ),
        ({**STATE_ACTION_GRID, "true_constraints": "up"}, "ENV.json: true_constraints: must be a list of [row, col"),
        (
            {**STATE_ACTION_GRID, "features": [[1], [0]]},
            'ENV.json: constraint_on: "state_action" with a "features" matrix is not implemented',
        ),
        (
            {**TABULAR, "constraint_on": "state_action", "true_constraints": [[1, 1]]},
            "ENV.json: true_constraints: action id 1 out of range [0, 1)",
        ),
        (
            {**TABULAR, "constraint_on": "state_action", "true_constraints": [[1, "up"]]},
            "ENV.json: true_constraints: with constraint_on state_action, must list [state, action] integer pairs",
        ),
    ],
)
def test_bad_state_action_keys_name_the_file_and_key(spec, fragment):
    with pytest.raises(ValueError) as raised:
        environment_from_spec(spec, "ENV.json")
    assert str(raised.value).startswith(fragment), str(raised.value)
    assert "\n" not in str(raised.value)
