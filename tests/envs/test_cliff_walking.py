"""CliffWalking with the cliff unknown to the model (:mod:`bicrl.envs.cliff_walking`)."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

from bicrl.envs.cliff_walking import cliff_walking_environment, nominal_cliff_walking_table
from bicrl.envs.transition_table import read_transition_table
from bicrl.model.mdp import dense_transitions

CLIFF = np.arange(37, 47)  # row 3, columns 1-10 of the 4 x 12 grid
START, GOAL = 36, 47


def _grid_move(state: int, move: int) -> int:
    """Where CliffWalking's move leads on the open grid (no cliff), clamped at the edges."""
    row, col = divmod(state, 12)
    d_row, d_col = [(-1, 0), (0, 1), (1, 0), (0, -1)][move]
    return min(max(row + d_row, 0), 3) * 12 + min(max(col + d_col, 0), 11)


@pytest.mark.parametrize("env_id", ["CliffWalking-v1", "CliffWalkingSlippery-v1"])
def test_the_nominal_table_is_the_open_grid_and_keeps_every_other_outcome(env_id):
    env = gymnasium.make(env_id)
    table, cliff, fall_reward = nominal_cliff_walking_table(env)
    original = read_transition_table(env.unwrapped.P)
    np.testing.assert_array_equal(np.flatnonzero(cliff), CLIFF)
    assert fall_reward == -100.0
    slippery = env_id.startswith("CliffWalkingSlippery")
    for state in range(48):
        for action in range(4):
            moves = [(action - 1) % 4, action, (action + 1) % 4] if slippery else [action]
            np.testing.assert_array_equal(table.next_state[state, action], [_grid_move(state, m) for m in moves])
    # Every move pays -1 and only entering the goal ends the episode.
    np.testing.assert_array_equal(table.reward, -1.0)
    np.testing.assert_array_equal(table.terminated, table.next_state == GOAL)
    kept = original.next_state != START
    for field in ("next_state", "reward", "terminated", "prob"):
        np.testing.assert_array_equal(getattr(table, field)[kept], getattr(original, field)[kept])


def test_the_environment_has_the_cliff_as_its_truth():
    environment = cliff_walking_environment(gymnasium.make("CliffWalking-v1"), gamma=0.9)
    mdp = environment.mdp
    np.testing.assert_array_equal(np.asarray(mdp.rewards), -1.0)
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(mdp.terminal)), [GOAL])
    np.testing.assert_array_equal(environment.start_states, [START])
    np.testing.assert_array_equal(np.flatnonzero(environment.true_constraints), CLIFF)
    assert environment.true_penalty == -100.0 and environment.grid_shape is None
    # Cliff cells are ordinary: walking right along the bottom row reaches the goal.
    dense = dense_transitions(mdp)
    for state in range(START, GOAL):
        assert dense[state, 1, state + 1] == 1.0


def test_a_table_that_is_not_cliff_walkings_is_refused():
    with pytest.raises(ValueError, match=r"^env.unwrapped.shape: must be \(rows, cols\)"):
        nominal_cliff_walking_table(gymnasium.make("FrozenLake-v1"))
    env = gymnasium.make("CliffWalking-v1")
    env.unwrapped.P[24][2] = [(1.0, 0, -100, False)]  # a fall from (2, 0) that lands on state 0, not the start
    with pytest.raises(ValueError, match=r"must return to the start"):
        nominal_cliff_walking_table(env)
    env = gymnasium.make("CliffWalking-v1")
    env.unwrapped.P[25][2] = [(1.0, START, -50, False)]  # one fall pays another reward
    with pytest.raises(ValueError, match=r"falls pay \[-100.0, -50.0\]"):
        nominal_cliff_walking_table(env)
