"""The point mass's grid and speeds chosen from recorded positions (:mod:`bicrl.model.discretisation`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bicrl.io import read_position_files
from bicrl.model.discretisation import (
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


@pytest.mark.parametrize(("mean_step", "n_cells"), [(0.1, 10), (0.05, 20), (1 / 7, 7)])
def test_the_spacing_is_the_median_step_and_the_speeds_cover_the_steps(mean_step, n_cells):
    trajectories = walks(np.random.default_rng(0), mean_step)
    chosen = discretisation_from_positions(trajectories)
    length = step_lengths(trajectories)
    assert chosen.n_grid == n_cells + 1
    # The spacing is the median step rounded to 1 / cells: within half a cell's worth of it.
    assert 1 / (n_cells + 0.5) <= np.median(length) <= 1 / (n_cells - 0.5)
    np.testing.assert_allclose(chosen.speeds, np.arange(1, len(chosen.speeds) + 1) / n_cells)
    # The fastest speed covers the 95th-percentile step, and one speed fewer would not.
    assert chosen.speeds[-1] >= np.quantile(length, SPEED_QUANTILE)
    assert len(chosen.speeds) == 1 or chosen.speeds[-2] < np.quantile(length, SPEED_QUANTILE)
    assert chosen.n_steps == length.size == sum(len(xy) - 1 for xy in trajectories)


def test_a_higher_sampling_rate_of_the_same_walk_gives_a_finer_grid_up_to_the_cap():
    coarse = walks(np.random.default_rng(1), 0.1)
    # The same paths sampled 4x as often (steps a quarter as long): 40 cells asked for, MAX_CELLS given.
    fractions = np.arange(4)[:, None] / 4
    fine = [
        np.concatenate([(xy[:-1, None] + (xy[1:] - xy[:-1])[:, None] * fractions).reshape(-1, 2), xy[-1:]])
        for xy in coarse
    ]
    assert discretisation_from_positions(coarse).n_grid == 11
    chosen = discretisation_from_positions(fine)
    assert chosen.n_grid == MAX_CELLS + 1 and chosen.speeds == (1 / MAX_CELLS,)


def test_long_steps_give_the_coarsest_grid_and_at_most_max_speeds():
    steps = [np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5], [1.0, 1.0]])]  # steps 0.5, 0.5, 0.5, 1.12
    chosen = discretisation_from_positions(steps)
    assert chosen.n_grid == MIN_CELLS + 1
    assert len(chosen.speeds) == MAX_SPEEDS and chosen.speeds[0] == pytest.approx(1 / MIN_CELLS)


def test_repeated_samples_do_not_change_the_choice():
    trajectories = walks(np.random.default_rng(2), 0.08)
    doubled = [np.repeat(xy, 2, axis=0) for xy in trajectories]  # every position recorded twice
    assert step_lengths(doubled).size == step_lengths(trajectories).size
    assert discretisation_from_positions(doubled)[:2] == discretisation_from_positions(trajectories)[:2]


def test_a_given_grid_keeps_its_spacing_and_only_the_speeds_are_chosen():
    trajectories = walks(np.random.default_rng(3), 0.1)
    chosen = discretisation_from_positions(trajectories, n_grid=31)
    assert chosen.n_grid == 31
    np.testing.assert_allclose(chosen.speeds, np.arange(1, MAX_SPEEDS + 1) / 30)  # 0.118 / (1/30) > 4: capped


def test_the_human_data_give_the_hand_tuned_grid():
    # paper_figures/human_demos.py: 12 x 12, speeds 0.04-0.16 (whose distinct moves are 1 and 2 cells).
    chosen = discretisation_from_positions(read_position_files(HUMAN_GLOB))
    assert chosen.n_grid == 12
    np.testing.assert_allclose(chosen.speeds, (1 / 11, 2 / 11))
    line = chosen.describe()
    assert "\n" not in line and line.startswith("Discretisation from 261 recorded steps: 12 x 12 grid")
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
    ],
)
def test_bad_input_raises_naming_it(trajectories, n_grid, match):
    with pytest.raises(ValueError, match=match):
        discretisation_from_positions(trajectories, n_grid=n_grid)
