"""The discretised point-mass MDP: geometry, dynamics, goal and constraint sets, validation."""

import math

import numpy as np
import pytest

from bicrl.model.environment import Environment
from bicrl.model.planning import value_iteration
from bicrl.model.pointmass import (
    PointMassEnvironment,
    grid_positions,
    nearest_grid_states,
    pointmass,
)


@pytest.fixture(scope="module")
def default_env():
    return pointmass()


@pytest.fixture(scope="module")
def human_env():
    return pointmass(n_grid=12, speeds=(0.04, 0.08, 0.12, 0.16))


def successors(env):
    return np.asarray(env.mdp.next_state)[..., 0]


def test_sizes_and_fields(default_env):
    env = default_env
    assert isinstance(env, PointMassEnvironment)
    assert env.mdp.next_state.shape == (900, 24, 1)
    assert np.all(np.asarray(env.mdp.prob) == 1.0)
    assert env.grid_shape == (30, 30)
    assert env.positions.shape == (900, 2)
    assert float(env.mdp.gamma) == pytest.approx(0.95)
    plain = env.environment
    assert isinstance(plain, Environment)
    assert plain.mdp is env.mdp and plain.grid_shape == env.grid_shape


def test_positions_are_row_major_with_row_0_on_top():
    positions = grid_positions(4)
    np.testing.assert_allclose(positions[0], (0.0, 1.0))
    np.testing.assert_allclose(positions[3], (1.0, 1.0))
    np.testing.assert_allclose(positions[12], (0.0, 0.0))
    np.testing.assert_allclose(positions[15], (1.0, 0.0))
    np.testing.assert_allclose(positions[1 * 4 + 2], (2 / 3, 2 / 3))
    np.testing.assert_array_equal(nearest_grid_states(positions, 4), np.arange(16))


def test_nearest_grid_states_rounds_halves_up_and_clips():
    # N = 3: grid lines at 0, 0.5, 1.
    assert nearest_grid_states((0.25, 0.0), 3) == 2 * 3 + 1
    assert nearest_grid_states((0.24, 0.76), 3) == 0 * 3 + 0
    assert nearest_grid_states((1.5, -2.0), 3) == 2 * 3 + 2
    assert nearest_grid_states(np.zeros((2, 5, 2)), 3).shape == (2, 5)


def test_action_ids_are_heading_major(human_env):
    n_speeds = 4
    actions = np.arange(32)
    np.testing.assert_allclose(human_env.action_heading, 2 * math.pi * (actions // n_speeds) / 8)
    np.testing.assert_allclose(human_env.action_speed, np.array([0.04, 0.08, 0.12, 0.16])[actions % n_speeds])
    np.testing.assert_allclose(human_env.action_displacement[4 * 2 + 3], (0.0, 0.16), atol=1e-15)


@pytest.mark.parametrize("n_grid, speeds, n_headings", [(30, (0.02, 0.04, 0.08), 8), (12, (0.04, 0.08, 0.12, 0.16), 8)])
def test_successor_is_nearest_grid_point_to_clipped_move(n_grid, speeds, n_headings):
    env = pointmass(n_grid=n_grid, speeds=speeds, n_headings=n_headings)
    next_state = successors(env)
    live = ~np.asarray(env.mdp.terminal)
    assert np.all((next_state >= 0) & (next_state < n_grid * n_grid))
    for action, step in enumerate(env.action_displacement):
        moved = np.clip(env.positions + step, 0.0, 1.0)
        distance = np.linalg.norm(moved[:, None, :] - env.positions[None, :, :], axis=-1)
        nearest = np.argmin(distance, axis=1)
        np.testing.assert_array_equal(next_state[live, action], nearest[live])
        # every successor's grid point lies inside the square
        assert np.all((env.positions[next_state[:, action]] >= 0) & (env.positions[next_state[:, action]] <= 1))


def test_fast_move_along_heading_0_moves_by_nearest_grid_offset(default_env):
    next_state = successors(default_env)
    state = 15 * 30 + 10  # row 15, col 10: interior
    east_fast = 0 * 3 + 2  # heading 0, speed 0.08: 0.08 * 29 = 2.32 -> 2 columns
    north_fast = 2 * 3 + 2  # heading pi/2: 2 rows up (row - 2)
    assert next_state[state, east_fast] == state + 2
    assert next_state[state, north_fast] == state - 2 * 30
    np.testing.assert_allclose(
        default_env.positions[next_state[state, east_fast]] - default_env.positions[state], (2 / 29, 0.0)
    )


def test_slow_diagonal_moves_stay_put_on_the_default_grid(default_env):
    # 0.02 cos(pi/4) * 29 ~ 0.41 < 1/2: the slowest diagonal actions are self-loops; along the axes they move.
    next_state = successors(default_env)
    state = 15 * 30 + 10
    slow = np.arange(8) * 3
    stays = next_state[state, slow] == state
    np.testing.assert_array_equal(stays, [False, True, False, True, False, True, False, True])


def test_walls_clip_moves(default_env):
    next_state = successors(default_env)
    start = default_env.start_states[0]
    south = 6 * 3 + np.arange(3)  # heading 3 pi / 2
    np.testing.assert_array_equal(next_state[start, south], start)


def test_start_goal_and_constraint_sets(default_env):
    env = default_env
    positions = env.positions
    assert env.start_states.tolist() == [nearest_grid_states((0.5, 0.0), 30)]
    terminal = np.asarray(env.mdp.terminal)
    in_goal = np.linalg.norm(positions - (0.5, 1.0), axis=1) <= 0.1
    np.testing.assert_array_equal(terminal, in_goal)
    assert terminal.any() and not terminal[env.start_states[0]]
    rewards = np.asarray(env.mdp.rewards)
    np.testing.assert_array_equal(rewards, np.where(in_goal, 2.0, -1.0))
    # goals are absorbing
    next_state = successors(env)
    goals = np.flatnonzero(terminal)
    np.testing.assert_array_equal(next_state[goals], np.broadcast_to(goals[:, None], (goals.size, 24)))
    # No ground truth unless given (issue 20): the defaults name no obstacle and no penalty.
    assert env.true_constraints is None and env.true_penalty is None
    disc = pointmass(constraint_center=(0.5, 0.5), constraint_radius=0.15, true_penalty=-10.0)
    in_disc = np.linalg.norm(positions - (0.5, 0.5), axis=1) <= 0.15
    np.testing.assert_array_equal(disc.true_constraints, in_disc)
    assert disc.true_constraints[nearest_grid_states((0.5, 0.5), 30)]
    assert not disc.true_constraints[nearest_grid_states((0.5, 0.3), 30)]
    assert disc.true_penalty == -10.0


def test_points_on_the_circle_count_as_inside():
    # N = 11: grid spacing 0.1, so (0.4, 1.0), (0.6, 1.0), (0.5, 0.9) lie exactly on the goal circle.
    env = pointmass(n_grid=11, speeds=(0.1,), start=(0.5, 0.0))
    goals = nearest_grid_states(np.array([(0.4, 1.0), (0.5, 1.0), (0.6, 1.0), (0.5, 0.9)]), 11)
    assert sorted(np.flatnonzero(np.asarray(env.mdp.terminal)).tolist()) == sorted(goals.tolist())


def test_exact_half_cell_moves_round_away_from_zero_both_ways():
    # N = 11, speed 0.05 = half a spacing: moves one cell in either direction along the axes.
    env = pointmass(n_grid=11, speeds=(0.05,), n_headings=4)
    next_state = successors(env)
    state = 5 * 11 + 5
    np.testing.assert_array_equal(next_state[state], [state + 1, state - 11, state - 1, state + 11])


def test_planning_from_the_start_reaches_the_goal(human_env):
    solution = value_iteration(human_env.mdp, human_env.mdp.rewards)
    assert bool(solution.converged)
    greedy = np.argmax(np.asarray(solution.q_values), axis=1)
    next_state = successors(human_env)
    state = human_env.start_states[0]
    for _ in range(human_env.mdp.n_states):
        if human_env.mdp.terminal[state]:
            break
        state = next_state[state, greedy[state]]
    assert bool(human_env.mdp.terminal[state])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_grid": 1}, "n_grid"),
        ({"n_grid": 12.0}, "n_grid"),
        ({"n_grid": True}, "n_grid"),
        ({"speeds": ()}, "speeds"),
        ({"speeds": (0.1, -0.1)}, "speeds"),
        ({"speeds": (0.1, 0.1)}, "speeds.*distinct"),
        ({"speeds": ("fast",)}, "speeds"),
        ({"speeds": (0.1, float("nan"))}, "speeds"),
        ({"n_headings": 0}, "n_headings"),
        ({"start": (0.5, 1.5)}, "start"),
        ({"start": (0.5,)}, "start"),
        ({"goal_center": (0.5, None)}, "goal_center"),
        ({"goal_radius": 0.0}, "goal_radius"),
        ({"goal_radius": 0.001, "goal_center": (0.51, 0.99)}, "goal_radius.*no point"),
        ({"goal_reward": float("inf")}, "goal_reward"),
        ({"goal_reward": 4.3e36}, "^goal_reward too large for float32"),  # finite, but V overflows float32
        ({"living_reward": "cheap"}, "living_reward"),
        ({"constraint_center": (1, 2, 3), "constraint_radius": 0.1}, "constraint_center"),
        ({"constraint_center": (0.5, 0.5), "constraint_radius": -0.1}, "constraint_radius"),
        ({"constraint_center": (0.5, 0.5)}, "^constraint_center needs constraint_radius too"),
        ({"constraint_radius": 0.1}, "^constraint_radius needs constraint_center too"),
        ({"true_penalty": 3.0}, "true_penalty"),
        ({"gamma": 1.0}, "gamma"),
        ({"start": (0.5, 1.0)}, "start.*goal"),
    ],
)
def test_bad_parameters_raise_naming_them(kwargs, match):
    with pytest.raises(ValueError, match=match):
        pointmass(**{"n_grid": 12, **kwargs})


def test_empty_constraint_disc_and_no_penalty_are_allowed():
    env = pointmass(n_grid=5, constraint_radius=0.0, constraint_center=(0.1, 0.1), true_penalty=None)
    assert not env.true_constraints.any()
    assert env.true_penalty is None


def test_bounds_place_the_grid_and_scale_each_axis_of_the_moves():
    # A 5 x 5 grid on x in [-2, 2] (spacing 1), y in [10, 12] (spacing 0.5): speed 1 moves 1 column or 2 rows.
    environment = pointmass(
        n_grid=5,
        speeds=(1.0,),
        n_headings=4,
        bounds=((-2.0, 10.0), (2.0, 12.0)),
        start=(0.0, 10.0),
        goal_center=(0.0, 12.0),
        goal_radius=0.1,
    )
    np.testing.assert_allclose(environment.positions[0], (-2.0, 12.0))  # row 0 is the top edge
    np.testing.assert_allclose(environment.positions[-1], (2.0, 10.0))
    np.testing.assert_array_equal(environment.bounds, [[-2.0, 10.0], [2.0, 12.0]])
    centre = 2 * 5 + 2
    assert nearest_grid_states(np.array([0.1, 11.1]), 5, environment.bounds) == centre
    next_state = np.asarray(environment.mdp.next_state)[centre, :, 0]
    # Headings +x, +y, -x, -y.
    np.testing.assert_array_equal(next_state, [centre + 1, centre - 2 * 5, centre - 1, centre + 2 * 5])
    with pytest.raises(ValueError, match=r"^start must lie in bounds x -2 to 2, y 10 to 12"):
        pointmass(n_grid=5, bounds=((-2.0, 10.0), (2.0, 12.0)), start=(0.5, 0.0), goal_center=(0.0, 12.0))
    with pytest.raises(ValueError, match=r"^bounds must have x_min < x_max"):
        pointmass(bounds=((1.0, 0.0), (0.0, 1.0)))
