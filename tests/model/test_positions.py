"""Continuous trajectories to state-action pairs, and reading position files."""

from pathlib import Path

import numpy as np
import pytest

from bicrl.io.positions import position_file_paths, read_position_files
from bicrl.model.pointmass import nearest_grid_states, pointmass
from bicrl.model.positions import positions_to_demonstrations

HUMAN_DATA = Path(__file__).resolve().parents[2] / "paper_figures" / "data" / "human_navigation"
HUMAN_SPEEDS = (0.04, 0.08, 0.12, 0.16)


@pytest.fixture
def rng():
    return np.random.default_rng(20240611)


@pytest.fixture(scope="module")
def distinct_env():
    # 0.04 * 29 = 1.16 -> 1 cell, diagonal 0.82 -> 1; 0.08 -> 2 cells, diagonal 1.64 -> 2: in the interior
    # all 16 actions have distinct successors and none stays put, so actions are identifiable.
    return pointmass(n_grid=30, speeds=(0.04, 0.08))


@pytest.fixture(scope="module")
def human_env():
    return pointmass(n_grid=12, speeds=HUMAN_SPEEDS)


def successors(env):
    return np.asarray(env.mdp.next_state)[..., 0]


def interior_walk(env, rng, n_steps, margin):
    """A random state path that keeps ``margin`` cells from the walls and avoids goals."""
    n_grid = env.n_grid
    next_state = successors(env)
    terminal = np.asarray(env.mdp.terminal)
    state = (n_grid // 2) * n_grid + n_grid // 2
    states, actions = [state], []
    while len(actions) < n_steps:
        action = int(rng.integers(env.mdp.n_actions))
        successor = next_state[state, action]
        row, col = divmod(int(successor), n_grid)
        if terminal[successor] or not (margin <= row < n_grid - margin and margin <= col < n_grid - margin):
            continue
        states.append(successor)
        actions.append(action)
        state = successor
    return np.array(states), np.array(actions)


def noisy_positions(env, states, rng):
    spacing = 1.0 / (env.n_grid - 1)
    noise = rng.uniform(-0.45 * spacing, 0.45 * spacing, size=(states.size, 2))
    return np.clip(env.positions[states] + noise, 0.0, 1.0)


def test_recovers_known_actions_exactly(distinct_env, rng):
    trajectories, true_states, true_actions = [], [], []
    for _ in range(3):
        states, actions = interior_walk(distinct_env, rng, n_steps=40, margin=3)
        trajectories.append(noisy_positions(distinct_env, states, rng))
        true_states.append(states[:-1])
        true_actions.append(actions)
    demos = positions_to_demonstrations(trajectories, distinct_env)
    np.testing.assert_array_equal(np.asarray(demos.state), np.concatenate(true_states))
    np.testing.assert_array_equal(np.asarray(demos.action), np.concatenate(true_actions))
    np.testing.assert_array_equal(np.asarray(demos.trajectory), np.repeat([0, 1, 2], 40))


def test_recovers_equivalent_actions_with_self_loops_and_duplicates(human_env, rng):
    # On 12 x 12 speed 0.04 always stays put and speeds 0.08 / 0.12 often share a successor:
    # the recovered action must have the true action's successor.
    next_state = successors(human_env)
    states, actions = interior_walk(human_env, rng, n_steps=60, margin=2)
    xy = noisy_positions(human_env, states, rng)
    moved = states[1:] != states[:-1]
    assert (~moved).any() and moved.any()

    demos = positions_to_demonstrations([xy], human_env, repeated_states="stay")
    state, action = np.asarray(demos.state), np.asarray(demos.action)
    np.testing.assert_array_equal(state, states[:-1])
    np.testing.assert_array_equal(next_state[state, action], states[1:])
    # Among equivalent actions, the nominal displacement nearest the grid displacement (0.08 along the axes,
    # whose grid step is 1/11 ~ 0.091; 0.12 on the diagonals, whose grid step is sqrt(2)/11 ~ 0.129).
    for s, a in zip(state, action, strict=True):
        equivalent = np.flatnonzero(next_state[s] == next_state[s, a])
        grid_step = human_env.positions[next_state[s, a]] - human_env.positions[s]
        mismatch = np.linalg.norm(human_env.action_displacement[equivalent] - grid_step, axis=1)
        assert mismatch[equivalent == a][0] == pytest.approx(mismatch.min(), abs=1e-12)
    axis_moves = np.isin(action % 4, (1, 2)) & (action // 4 % 2 == 0)
    diagonal_moves = np.isin(action % 4, (1, 2)) & (action // 4 % 2 == 1)
    assert np.all(human_env.action_speed[action[axis_moves]] == 0.08)
    assert np.all(human_env.action_speed[action[diagonal_moves]] == 0.12)

    dropped = positions_to_demonstrations([xy], human_env)
    np.testing.assert_array_equal(np.asarray(dropped.state), states[:-1][moved])
    np.testing.assert_array_equal(np.asarray(dropped.action), action[moved])


def test_stays_are_dropped_where_no_self_loop_exists(distinct_env):
    interior = distinct_env.positions[15 * 30 + 15]
    xy = np.array([interior, interior + 0.001, interior + (0.04, 0.0)])
    demos = positions_to_demonstrations([xy], distinct_env, repeated_states="stay")
    assert np.asarray(demos.state).tolist() == [15 * 30 + 15]
    assert np.asarray(demos.action).tolist() == [0]  # heading 0, speed 0.04: one cell east


def test_a_step_across_a_cell_border_is_a_move_not_a_stay(human_env):
    # 0.045 -> col 0, 0.047 -> col 1 (border at 1/22 ~ 0.04545): the nearest successor to the observed point
    # would be the cell itself, but the agent left it: matched among the actions that leave.
    demos = positions_to_demonstrations([np.array([(0.045, 0.5), (0.047, 0.5)])], human_env)
    state = nearest_grid_states((0.045, 0.5), 12)
    assert np.asarray(demos.state).tolist() == [state]
    assert np.asarray(demos.action).tolist() == [0 * 4 + 1]  # east at 0.08, the slower of 0.08 / 0.12


def test_a_jump_beyond_the_fastest_action_is_matched_to_the_best_action(human_env):
    # 4 cells east in one step; the fastest east move is 2 cells. The next pair starts from the observed state.
    start, jump, after = (1 / 11, 0.5), (5 / 11, 0.5), (6 / 11, 0.5)
    demos = positions_to_demonstrations([np.array([start, jump, after])], human_env)
    states = nearest_grid_states(np.array([start, jump]), 12)
    np.testing.assert_array_equal(np.asarray(demos.state), states)
    next_state = successors(human_env)
    assert next_state[states[0], int(demos.action[0])] == states[0] + 2
    assert int(demos.action[0]) == 0 * 4 + 3  # heading 0, speed 0.16


def test_trajectory_ends_at_the_first_goal_state(human_env):
    xy = np.array([(0.5, 0.8), (0.5, 0.9), (0.5, 1.0), (0.6, 1.0), (0.5, 0.9)])
    demos = positions_to_demonstrations([xy, xy[:1]], human_env)
    assert demos.n_pairs == 2
    assert not np.asarray(human_env.mdp.terminal)[np.asarray(demos.state)].any()
    assert np.asarray(demos.trajectory).tolist() == [0, 0]


def test_human_trajectories_give_pairs_on_the_authors_grid(human_env):
    trajectories = read_position_files(HUMAN_DATA / "*.csv")
    assert len(trajectories) == 19
    assert all(t.ndim == 2 and t.shape[1] == 2 and 13 <= t.shape[0] <= 18 for t in trajectories)
    demos = positions_to_demonstrations(trajectories, human_env)
    trajectory = np.asarray(demos.trajectory)
    assert np.array_equal(np.unique(trajectory), np.arange(19))  # every person's trajectory contributes
    # Regression value for these conventions: 234 moves (24 more steps stay in one cell).
    assert demos.n_pairs == 234
    assert positions_to_demonstrations(trajectories, human_env, repeated_states="stay").n_pairs == 258
    # every trajectory starts next to the start state, and they all reach the goal
    first = np.asarray(demos.state)[np.r_[0, np.flatnonzero(np.diff(trajectory)) + 1]]
    start_row, start_col = divmod(int(human_env.start_states[0]), 12)
    assert np.all(np.abs(first // 12 - start_row) <= 1) and np.all(np.abs(first % 12 - start_col) <= 1)
    reached = nearest_grid_states(np.array([t[-1] for t in trajectories]), 12)
    assert np.asarray(human_env.mdp.terminal)[reached].all()


def test_human_readme_keeps_attribution():
    text = (HUMAN_DATA / "README.md").read_text()
    assert "Papadimitriou" in text and "gitcal/BICRL" in text


@pytest.mark.parametrize(
    "trajectories, match",
    [
        ([], "trajectories is empty"),
        ([np.zeros((3, 3))], r"trajectories\[0\] must have shape"),
        ([np.zeros((2, 2)), np.zeros((0, 2))], r"trajectories\[1\] is empty"),
        ([np.array([(0.1, 0.1), (0.2, 1.2)])], r"trajectories\[0\] position 1"),
        ([np.array([(0.1, np.nan)])], r"trajectories\[0\] position 0"),
        ([np.array([(0.1, 0.1)]), np.array([(0.5, 0.5), (0.51, 0.5)])], "no state-action pairs"),
    ],
)
def test_bad_trajectories_raise(human_env, trajectories, match):
    with pytest.raises(ValueError, match=match):
        positions_to_demonstrations(trajectories, human_env)


def test_bad_environment_or_option_raise(human_env):
    xy = [np.array([(0.5, 0.0), (0.5, 0.2)])]
    with pytest.raises(ValueError, match="PointMassEnvironment"):
        positions_to_demonstrations(xy, human_env.environment)
    with pytest.raises(ValueError, match="repeated_states"):
        positions_to_demonstrations(xy, human_env, repeated_states="keep")


def write(path, content):
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return path


def test_reads_headers_crlf_bom_and_blank_lines(tmp_path):
    write(tmp_path / "b.csv", "x,y\r\n0.1,0.2\r\n\r\n0.3, 0.4\r\n")
    write(tmp_path / "a.csv", b"\xef\xbb\xbf0.5,0.6\n1,0\n\n")
    write(tmp_path / "c.csv", '"X", "Y"\n0,1\n')
    trajectories = read_position_files(str(tmp_path / "*.csv"))
    np.testing.assert_array_equal(trajectories[0], [(0.5, 0.6), (1.0, 0.0)])
    np.testing.assert_array_equal(trajectories[1], [(0.1, 0.2), (0.3, 0.4)])
    np.testing.assert_array_equal(trajectories[2], [(0.0, 1.0)])
    # explicit paths keep their order; a file named twice is read once
    names = [p.name for p in position_file_paths([tmp_path / "c.csv", tmp_path / "a.csv", str(tmp_path / "*.csv")])]
    assert names == ["c.csv", "a.csv", "b.csv"]


@pytest.mark.parametrize(
    "content, line, match",
    [
        ("0.1,0.2\n0.3,1.5\n", 2, "outside the unit square"),
        ("0.1,0.2\n-0.01,0.5\n", 2, "outside the unit square"),
        ("0.1,0.2\n\n0.3,nan\n", 3, "not finite"),
        ("0.1,inf\n", 1, "not finite"),
        ("a,b\n0.1,0.2\n", 1, "header x,y"),
        ("x,y,z\n0.1,0.2\n", 1, "2 columns"),
        ("0.1,0.2\nx,y\n", 2, "two numbers"),
        ("0.1,0.2\n0.3,0.4,0.5\n", 2, "2 columns"),
        ("0.1;0.2\n", 1, "2 columns"),
        ("0.1,0.2\n0.3,\n", 2, "two numbers"),
        ("0.1,0.2\n0.3,abc\n", 2, "two numbers"),
        ("", 1, "no positions"),
        ("\n\n", 3, "no positions"),
        ("x,y\n", 2, "no positions"),
        (b"0.1,0.2\n0.3,0.4\n0.5,0.6\xff\n", 3, "not valid UTF-8"),
    ],
)
def test_bad_position_files_name_file_and_line(tmp_path, content, line, match):
    path = write(tmp_path / "bad.csv", content)
    with pytest.raises(ValueError, match=match) as error:
        read_position_files(path, bounds=[[0, 0], [1, 1]])
    assert f"{path}: line {line}:" in str(error.value)


def test_positions_outside_given_bounds_name_them_and_none_bounds_accept_any_finite_position(tmp_path):
    path = write(tmp_path / "metres.csv", "x,y\n-3.5,2\n4,12.5\n")
    (xy,) = read_position_files(path)
    np.testing.assert_array_equal(xy, [(-3.5, 2.0), (4.0, 12.5)])
    with pytest.raises(
        ValueError, match=r"line 3: position \(4.0, 12.5\) lies outside the bounds \[\[-5, 0\], \[5, 10\]\]"
    ):
        read_position_files(path, bounds=[[-5, 0], [5, 10]])
    with pytest.raises(ValueError, match="^bounds must be"):
        read_position_files(path, bounds=[[1, 0], [0, 1]])


def test_missing_files_and_patterns_raise(tmp_path):
    with pytest.raises(ValueError, match="matches no file"):
        read_position_files(str(tmp_path / "*.csv"))
    with pytest.raises(ValueError, match="does not exist"):
        read_position_files(tmp_path / "missing.csv")
    with pytest.raises(ValueError, match="does not exist"):
        read_position_files(str(tmp_path))
    with pytest.raises(ValueError, match="empty"):
        read_position_files([])
    with pytest.raises(ValueError, match="paths or glob patterns"):
        read_position_files([3])
