import numpy as np
import pytest

from bicrl.model import dense_transitions, gridworld, paper_gridworld

UP, DOWN, LEFT, RIGHT = range(4)


def test_rows_sum_to_one_and_slip_split():
    environment = gridworld(3, 4, goal=[(0, 0)], start=[(2, 3)], slip=0.1)
    dense = dense_transitions(environment.mdp)
    np.testing.assert_allclose(dense.sum(axis=-1), 1.0, atol=1e-6)
    centre = 1 * 4 + 1  # (1, 1)
    np.testing.assert_allclose(dense[centre, UP, 0 * 4 + 1], 0.9, atol=1e-6)
    np.testing.assert_allclose(dense[centre, UP, 1 * 4 + 0], 0.05, atol=1e-6)
    np.testing.assert_allclose(dense[centre, UP, 1 * 4 + 2], 0.05, atol=1e-6)
    np.testing.assert_allclose(dense[centre, RIGHT, 0 * 4 + 1], 0.05, atol=1e-6)
    np.testing.assert_allclose(dense[centre, RIGHT, 2 * 4 + 1], 0.05, atol=1e-6)
    np.testing.assert_allclose(dense[centre, RIGHT, 1 * 4 + 2], 0.9, atol=1e-6)


def test_walls_leave_the_agent_in_place():
    environment = gridworld(2, 2, goal=[(1, 1)], start=[(0, 0)], slip=0.2)
    dense = dense_transitions(environment.mdp)
    # From (0, 0), up is off the grid (stay), its slips go left (stay) and right.
    np.testing.assert_allclose(dense[0, UP], [0.8 + 0.1, 0.1, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(dense[0, LEFT], [0.8 + 0.1, 0.0, 0.1, 0.0], atol=1e-6)


def test_row_major_ids_and_terminal_goals():
    environment = gridworld(3, 5, goal=[(2, 4), (0, 1)], start=[(1, 3)], living_reward=-0.5, goal_reward=3.0)
    assert environment.mdp.n_states == 15
    assert sorted(np.flatnonzero(np.asarray(environment.mdp.terminal)).tolist()) == [1, 14]
    assert environment.start_states.tolist() == [1 * 5 + 3]
    rewards = np.asarray(environment.mdp.rewards)
    assert rewards[1] == 3.0 and rewards[14] == 3.0 and rewards[0] == -0.5
    dense = dense_transitions(environment.mdp)
    np.testing.assert_allclose(dense[14, :, 14], 1.0)  # absorbing


def test_paper_layout():
    environment = paper_gridworld()
    assert environment.grid_shape == (8, 10)
    assert sorted(np.flatnonzero(environment.true_constraints).tolist()) == [4, 14, 24, 40, 41, 42]
    assert environment.true_penalty == -10.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rows": 0}, "rows must be a positive integer"),
        ({"goal": [(3, 0)]}, r"goal cell \[3, 0\] is off the 3 x 3 grid"),
        ({"start": [(0, -1)]}, "start cell"),
        ({"start": [1, 2, 3]}, r"start must be a list of \[row, col\] pairs"),
        ({"slip": 1.5}, "slip"),
        ({"gamma": 1.0}, "gamma"),
        ({"true_penalty": 2.0}, "true_penalty"),
        ({"goal": []}, "goal must name at least one cell"),
    ],
)
def test_bad_layouts(kwargs, match):
    arguments = {"rows": 3, "cols": 3, "goal": [(0, 0)], "start": [(2, 2)], **kwargs}
    with pytest.raises(ValueError, match=match):
        gridworld(**arguments)
