"""The point mass's bounds, grid and speeds chosen from recorded positions (:mod:`bicrl.model.discretisation`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bicrl.io import read_position_files
from bicrl.model.discretisation import (
    MARGIN_STEPS,
    MAX_CELLS,
    MAX_SPEEDS,
    MIN_CELLS,
    SPEED_QUANTILE,
    discretisation_from_positions,
    step_lengths,
)

HUMAN_GLOB = str(Path(__file__).resolve().parents[2] / "paper_figures" / "data" / "human_navigation" / "*.csv")


def walks(rng, mean_step, n_trajectories=6, jitter=0.2):
    """Upward walks from y = 0 with step lengths uniform in mean_step * [1 - jitter, 1 + jitter], headings near +y.

    As many steps as stay below y = 0.9, so that no step is cut short by the square's edge.
    """
    n_steps = int(0.9 / (mean_step * (1 + jitter)))
    trajectories = []
    for _ in range(n_trajectories):
        length = mean_step * rng.uniform(1 - jitter, 1 + jitter, n_steps)
        heading = np.pi / 2 + rng.uniform(-0.3, 0.3, n_steps)
        start = np.array([rng.uniform(0.3, 0.7), 0.0])
        steps = length[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        trajectories.append(np.clip(start + np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)]), 0, 1))
    return trajectories


def square_side(chosen) -> float:
    (x_min, y_min), (x_max, y_max) = chosen.bounds
    assert x_max - x_min == pytest.approx(y_max - y_min)  # chosen from the data: a square
    return x_max - x_min


@pytest.mark.parametrize("mean_step", [0.1, 0.05, 1 / 7])
def test_the_spacing_is_the_median_step_and_the_speeds_cover_the_steps(mean_step):
    trajectories = walks(np.random.default_rng(0), mean_step)
    chosen = discretisation_from_positions(trajectories)
    length = step_lengths(trajectories)
    median = np.median(length)
    side, n_cells = square_side(chosen), chosen.n_grid - 1
    assert MIN_CELLS <= n_cells <= MAX_CELLS
    # The spacing is the median step rounded to side / cells: within half a cell's worth of it.
    assert side / (n_cells + 0.5) <= median <= side / (n_cells - 0.5)
    assert chosen.spacing == pytest.approx(side / n_cells)
    np.testing.assert_allclose(chosen.speeds, np.arange(1, len(chosen.speeds) + 1) * chosen.spacing)
    # The fastest speed covers the 95th-percentile step, and one speed fewer would not.
    assert chosen.speeds[-1] >= np.quantile(length, SPEED_QUANTILE)
    assert len(chosen.speeds) == 1 or chosen.speeds[-2] < np.quantile(length, SPEED_QUANTILE)
    assert chosen.n_steps == length.size == sum(len(xy) - 1 for xy in trajectories)


@pytest.mark.parametrize("shift", [(0.0, 0.0), (-40.0, 7.5)])
def test_the_bounds_are_the_extent_plus_one_median_step_made_square_wherever_the_data_lie(shift):
    trajectories = [xy + np.asarray(shift) for xy in walks(np.random.default_rng(4), 0.08)]
    chosen = discretisation_from_positions(trajectories)
    xy = np.concatenate(trajectories)
    margin = MARGIN_STEPS * chosen.median_step
    (x_min, y_min), (x_max, y_max) = chosen.bounds
    lower, upper = xy.min(axis=0), xy.max(axis=0)
    # The walks are taller than wide: y gets the margin exactly, x is widened about the data's centre.
    assert (y_min, y_max) == pytest.approx((lower[1] - margin, upper[1] + margin))
    assert x_min < lower[0] - margin and x_max > upper[0] + margin
    assert (x_min + x_max) / 2 == pytest.approx((lower[0] + upper[0]) / 2)
    assert square_side(chosen) == pytest.approx(upper[1] - lower[1] + 2 * margin)
    np.testing.assert_array_equal(chosen.extent, [lower, upper])
    # Moving the data moves the bounds only: the grid and speeds are the same.
    unshifted = discretisation_from_positions(walks(np.random.default_rng(4), 0.08))
    assert chosen.n_grid == unshifted.n_grid and chosen.speeds == pytest.approx(unshifted.speeds)


def test_given_bounds_are_kept_and_the_spacing_follows_their_longer_side():
    trajectories = walks(np.random.default_rng(5), 0.1)
    chosen = discretisation_from_positions(trajectories, bounds=((0.0, 0.0), (2.0, 1.0)))
    assert chosen.bounds == ((0.0, 0.0), (2.0, 1.0))
    assert chosen.n_grid - 1 == round(2.0 / chosen.median_step) == 20 and chosen.spacing == pytest.approx(2.0 / 20)
    assert "bounds x 0 to 2, y 0 to 1 from the environment" in chosen.describe(("bounds",))


def test_a_higher_sampling_rate_of_the_same_walk_gives_a_finer_grid_up_to_the_cap():
    coarse = walks(np.random.default_rng(1), 0.1)
    # The same paths sampled 4x as often (steps a quarter as long): over 40 cells asked for, MAX_CELLS given.
    fractions = np.arange(4)[:, None] / 4
    fine = [
        np.concatenate([(xy[:-1, None] + (xy[1:] - xy[:-1])[:, None] * fractions).reshape(-1, 2), xy[-1:]])
        for xy in coarse
    ]
    assert discretisation_from_positions(coarse).n_grid < MAX_CELLS + 1
    chosen = discretisation_from_positions(fine)
    assert chosen.n_grid == MAX_CELLS + 1 and chosen.speeds == pytest.approx((chosen.spacing,))


def test_long_steps_give_the_coarsest_grid():
    steps = [np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5], [1.0, 1.0]])]  # steps 0.5, 0.5, 0.5, 1.12
    chosen = discretisation_from_positions(steps)
    assert chosen.n_grid == MIN_CELLS + 1 and chosen.spacing == pytest.approx(square_side(chosen) / MIN_CELLS)
    assert 1 <= len(chosen.speeds) <= MAX_SPEEDS


def test_repeated_samples_do_not_change_the_choice():
    trajectories = walks(np.random.default_rng(2), 0.08)
    doubled = [np.repeat(xy, 2, axis=0) for xy in trajectories]  # every position recorded twice
    assert step_lengths(doubled).size == step_lengths(trajectories).size
    assert discretisation_from_positions(doubled)[:3] == discretisation_from_positions(trajectories)[:3]


def test_a_given_grid_keeps_its_spacing_and_only_the_speeds_are_chosen():
    trajectories = walks(np.random.default_rng(3), 0.1)
    chosen = discretisation_from_positions(trajectories, n_grid=31)
    assert chosen.n_grid == 31
    # 0.118 / (side / 30) > 4 multiples: capped at MAX_SPEEDS.
    np.testing.assert_allclose(chosen.speeds, np.arange(1, MAX_SPEEDS + 1) * square_side(chosen) / 30)


def test_the_human_data_give_a_square_around_them():
    # The data span x 0.14-0.83, y 0.01-1.00: y plus a median step (0.087) each side, x widened to it.
    chosen = discretisation_from_positions(read_position_files(HUMAN_GLOB))
    assert chosen.n_grid == 14
    np.testing.assert_allclose(chosen.speeds, (chosen.spacing, 2 * chosen.spacing))
    np.testing.assert_allclose(chosen.bounds, ((-0.0935, -0.0808), (1.0695, 1.0822)), atol=5e-5)
    line = chosen.describe()
    assert "\n" not in line and line.startswith("Discretisation from 261 recorded steps: bounds x -0.0935 to 1.07")
    assert "14 x 14 grid (spacing 0.0895" in line
    # The authors' unit square gives their 12 x 12 grid (speeds 1/11, 2/11).
    unit = discretisation_from_positions(read_position_files(HUMAN_GLOB), bounds=((0, 0), (1, 1)))
    assert unit.n_grid == 12
    np.testing.assert_allclose(unit.speeds, (1 / 11, 2 / 11))
    assert "12 x 12 grid from the environment" in discretisation_from_positions(
        read_position_files(HUMAN_GLOB), n_grid=12
    ).describe(("n_grid",))


@pytest.mark.parametrize(
    ("trajectories", "n_grid", "match"),
    [
        ([np.array([[0.5, 0.5], [0.5, 0.5]]), np.array([[0.1, 0.1]])], None, "^no trajectory moves"),
        ([], None, "^trajectories is empty"),
        ([np.zeros((3, 3))], None, r"^trajectories\[0\] must be a finite \(T, 2\) array"),
        ([np.array([[0.0, 0.0], [0.1, 0.0]])], 1, "^n_grid must be an integer >= 2, got 1"),
        ([np.array([[0.0, 0.0], [0.1, 0.0]])], "flat", "^bounds must be"),
    ],
)
def test_bad_input_raises_naming_it(trajectories, n_grid, match):
    bounds = ((0.0, 0.0), (1.0, 0.0)) if n_grid == "flat" else None
    with pytest.raises(ValueError, match=match):
        discretisation_from_positions(trajectories, n_grid=None if n_grid == "flat" else n_grid, bounds=bounds)
