"""The ``"pointmass"`` form of ENV.json and the ``x``/``y`` coordinates of a point-mass posterior."""

from __future__ import annotations

import inspect
import json

import numpy as np
import pytest

from bicrl.analysis.convert import environment_state_coords, samples_to_datatree
from bicrl.analysis.summary import posterior_mean_constraints, state_vector, summary_table
from bicrl.io import (
    ENVIRONMENT_FORMATS,
    environment_from_spec,
    read_environment,
    read_posterior,
    write_environment_spec,
    write_posterior,
)
from bicrl.model import gridworld
from bicrl.model.pointmass import PointMassEnvironment, pointmass

# A small point mass whose goal disc holds grid points (spacing 0.25).
SMALL = {
    "type": "pointmass",
    "n_grid": 5,
    "speeds": [0.25, 0.5],
    "goal_radius": 0.3,
    "constraint_center": [0.5, 0.5],
    "constraint_radius": 0.3,
}
SMALL_KWARGS = {
    "n_grid": 5,
    "speeds": (0.25, 0.5),
    "goal_radius": 0.3,
    "constraint_center": (0.5, 0.5),
    "constraint_radius": 0.3,
}


def write_json(path, spec):
    path.write_text(json.dumps(spec))
    return path


def assert_same_environment(got, expected):
    assert isinstance(got, PointMassEnvironment)
    for name in ("next_state", "prob", "rewards", "terminal"):
        np.testing.assert_array_equal(np.asarray(getattr(got.mdp, name)), np.asarray(getattr(expected.mdp, name)))
    assert float(got.mdp.gamma) == float(expected.mdp.gamma)
    np.testing.assert_array_equal(got.start_states, expected.start_states)
    np.testing.assert_array_equal(got.true_constraints, expected.true_constraints)
    np.testing.assert_array_equal(got.positions, expected.positions)
    np.testing.assert_array_equal(got.action_speed, expected.action_speed)
    assert got.grid_shape == expected.grid_shape
    assert got.true_penalty == expected.true_penalty


def test_keys_are_the_parameters_of_pointmass():
    form = ENVIRONMENT_FORMATS["pointmass"]
    assert form.required == ()
    assert set(form.optional) == set(inspect.signature(pointmass).parameters)


def test_spec_defaults_and_overrides():
    assert_same_environment(environment_from_spec({"type": "pointmass"}), pointmass())
    environment = environment_from_spec(
        {
            "type": "pointmass",
            "n_grid": 12,
            "speeds": [0.04, 0.08, 0.12, 0.16],
            "start": [0.5, 0.0],
            "true_penalty": None,
        }
    )
    assert environment.mdp.n_states == 144 and environment.mdp.n_actions == 32 and environment.true_penalty is None


@pytest.mark.parametrize(
    "spec, match",
    [
        ({"type": "pointmass", "n_grid": 12, "radius": 0.1, "speed": 1}, "^environment: radius: unknown key"),
        ({"type": "point-mass"}, "^environment: type: unknown environment type 'point-mass'"),
        ({"n_grid": 12}, "^environment: type: missing required key"),
        (["pointmass"], "^environment: must be a JSON object, got list"),
        ({"type": "pointmass", "n_grid": "12"}, "^environment: n_grid: must be an integer"),
    ],
)
def test_spec_errors(spec, match):
    with pytest.raises(ValueError, match=match):
        environment_from_spec(spec)


def test_type_alone_gives_the_defaults(tmp_path):
    environment = read_environment(write_json(tmp_path / "env.json", {"type": "pointmass"}))
    assert_same_environment(environment, pointmass())
    assert environment.grid_shape == (30, 30)
    assert environment.mdp.n_actions == 24
    # Nobody said where an obstacle is: no true constraints, no true penalty (issue 20).
    assert environment.true_constraints is None
    assert environment.true_penalty is None


def test_every_key_reaches_the_builder(tmp_path):
    spec = {
        "type": "pointmass",
        "n_grid": 12,
        "speeds": [0.05, 0.1, 0.15, 0.2],
        "n_headings": 4,
        "start": [0.25, 0.0],
        "goal_center": [0.75, 1.0],
        "goal_radius": 0.15,
        "goal_reward": 5.0,
        "living_reward": -2,
        "constraint_center": [0.5, 0.4],
        "constraint_radius": 0.2,
        "true_penalty": -7.5,
        "gamma": 0.9,
        "bounds": [[-0.5, 0.0], [1.5, 1.0]],
    }
    assert set(spec) - {"type"} == set(inspect.signature(pointmass).parameters)
    path = write_environment_spec(tmp_path / "env.json", spec)
    expected = pointmass(
        n_grid=12,
        speeds=(0.05, 0.1, 0.15, 0.2),
        n_headings=4,
        start=(0.25, 0.0),
        goal_center=(0.75, 1.0),
        goal_radius=0.15,
        goal_reward=5.0,
        living_reward=-2.0,
        constraint_center=(0.5, 0.4),
        constraint_radius=0.2,
        true_penalty=-7.5,
        gamma=0.9,
        bounds=((-0.5, 0.0), (1.5, 1.0)),
    )
    assert_same_environment(read_environment(path), expected)
    np.testing.assert_array_equal(read_environment(path).bounds, [[-0.5, 0.0], [1.5, 1.0]])


def test_null_or_absent_true_penalty_means_none():
    environment = environment_from_spec({**SMALL, "true_penalty": None})
    assert environment.true_penalty is None
    assert environment_from_spec(SMALL).true_penalty is None  # no ground truth unless given (issue 20)
    assert environment_from_spec({**SMALL, "true_penalty": -10.0}).true_penalty == -10.0


NAN = float("nan")

BAD_POINTMASS = [
    ({"n_grid": 3.0}, "n_grid", "must be an integer"),
    ({"n_grid": "12"}, "n_grid", "must be an integer"),
    ({"n_grid": 1}, "n_grid", "must be an integer in [2,"),
    ({"n_grid": True}, "n_grid", "must be an integer"),
    ({"n_headings": 0}, "n_headings", "must be an integer in [1,"),
    ({"speeds": 0.1}, "speeds", "non-empty list of numbers"),
    ({"speeds": []}, "speeds", "non-empty list of numbers"),
    ({"speeds": [0.25, True]}, "speeds", "non-empty list of numbers"),
    ({"speeds": [0.25, "0.5"]}, "speeds", "non-empty list of numbers"),
    ({"speeds": [0.25, NAN]}, "speeds", "finite"),
    ({"speeds": [0.25, -0.5]}, "speeds", "positive"),
    ({"speeds": [0.25, 0.25]}, "speeds", "distinct"),
    ({"start": [0.5]}, "start", "[x, y] pair"),
    ({"start": [0.5, 0.0, 1.0]}, "start", "[x, y] pair"),
    ({"start": "centre"}, "start", "[x, y] pair"),
    ({"start": [1.5, 0.0]}, "start", "unit square"),
    ({"bounds": [[0, 0], [2, 2]], "start": [2.5, 0.0]}, "start", "bounds x 0 to 2, y 0 to 2"),
    ({"bounds": [[0, 0]]}, "bounds", "[[x_min, y_min], [x_max, y_max]]"),
    ({"bounds": [[0, 0], [1, "1"]]}, "bounds", "[x, y] pair"),
    ({"bounds": [[0, 1], [1, 0]]}, "bounds", "y_min < y_max"),
    ({"start": [0.5, 1.0]}, "start", "goal set"),
    ({"goal_center": [NAN, 1.0]}, "goal_center", "finite"),
    ({"goal_radius": 0.0}, "goal_radius", "positive"),
    ({"goal_radius": 0.01, "goal_center": [0.6, 1.0]}, "goal_radius", "contains no point"),
    ({"goal_reward": "2"}, "goal_reward", "must be a number"),
    ({"living_reward": NAN}, "living_reward", "finite"),
    ({"constraint_center": [0.5, None]}, "constraint_center", "[x, y] pair"),
    ({"constraint_radius": -0.1}, "constraint_radius", ">= 0"),
    ({"true_penalty": 1.0}, "true_penalty", "<= 0"),
    ({"true_penalty": "-10"}, "true_penalty", "must be a number"),
    ({"gamma": 1.0}, "gamma", "(0, 1)"),
    ({"rows": 5}, "rows", "unknown key for type 'pointmass'"),
]


@pytest.mark.parametrize(("change", "key", "fragment"), BAD_POINTMASS)
def test_bad_pointmass_raises_naming_file_and_key(tmp_path, change, key, fragment):
    path = write_json(tmp_path / "env.json", {**SMALL, **change})
    with pytest.raises(ValueError) as info:
        read_environment(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}: "), message
    assert fragment in message


@pytest.mark.parametrize(
    ("given", "missing"), [("constraint_center", "constraint_radius"), ("constraint_radius", "constraint_center")]
)
def test_a_constraint_disc_needs_both_its_centre_and_its_radius(tmp_path, given, missing):
    spec = {key: value for key, value in SMALL.items() if key != missing}
    path = write_json(tmp_path / "env.json", spec)
    with pytest.raises(ValueError, match=f"^{path}: {given}: needs {missing} too"):
        read_environment(path)


def test_write_environment_spec_refuses_a_bad_pointmass_before_writing(tmp_path):
    with pytest.raises(ValueError, match="speeds"):
        write_environment_spec(tmp_path / "env.json", {**SMALL, "speeds": []})
    assert not (tmp_path / "env.json").exists()


# --------------------------------------------------------------------------- posterior coordinates


def point_mass_tree(environment, grid_shape):
    rng = np.random.default_rng(5)
    n_states = environment.mdp.n_states
    samples = {
        "constraints": rng.integers(0, 2, size=(2, 6, n_states)).astype(np.int32),
        "penalty": rng.uniform(-30, 0, size=(2, 6)).astype(np.float32),
    }
    sample_stats = {"lp": rng.normal(size=(2, 6)), "acceptance_rate": rng.uniform(size=(2, 6))}
    map_estimate = {"constraints": samples["constraints"][:, 0], "penalty": samples["penalty"][:, 0], "lp": np.zeros(2)}
    tree = samples_to_datatree(
        samples, sample_stats, map_estimate, grid_shape, {"sampler": "gridwalk"}, environment_state_coords(environment)
    )
    return tree, samples


@pytest.mark.parametrize("layout", ["grid", "flat"])
def test_positions_survive_the_netcdf_round_trip(tmp_path, layout):
    environment = pointmass(**SMALL_KWARGS)
    grid_shape = environment.grid_shape if layout == "grid" else None
    tree, samples = point_mass_tree(environment, grid_shape)
    back = read_posterior(write_posterior(tmp_path / "posterior.nc", tree))
    for group in ("posterior", "map_estimate"):
        constraints = back[group]["constraints"]
        state_dims = ("row", "col") if layout == "grid" else ("state",)
        for name, column in (("x", 0), ("y", 1)):
            coordinate = constraints.coords[name]
            assert coordinate.dims == state_dims
            # Read in state order, each bit's coordinates are its state's position.
            np.testing.assert_array_equal(coordinate.values.reshape(-1), environment.positions[:, column])
    # The bits themselves, flattened row-major, are still in state order.
    np.testing.assert_array_equal(
        back["posterior"]["constraints"].values.reshape(2, 6, -1), samples["constraints"].astype(np.int32)
    )
    mean = posterior_mean_constraints(back)
    # The mean keeps the posterior's state dims and the positions as coordinates.
    assert mean.dims == state_dims and set(mean.coords) >= {"x", "y"}
    np.testing.assert_allclose(state_vector(mean), samples["constraints"].mean(axis=(0, 1)))
    assert list(summary_table(back).index) == ["penalty"]


def test_a_state_is_found_by_its_position():
    environment = pointmass(**SMALL_KWARGS)
    tree, samples = point_mass_tree(environment, environment.grid_shape)
    constraints = tree["posterior"]["constraints"]
    at = (constraints.x == 0.75) & (constraints.y == 0.25)  # row 3, col 3 of the 5 x 5 grid
    state = 3 * 5 + 3
    np.testing.assert_allclose(environment.positions[state], [0.75, 0.25])
    np.testing.assert_array_equal(
        constraints.where(at, drop=True).values.reshape(2, 6), samples["constraints"][..., state]
    )


def test_environments_without_positions_get_no_coordinates():
    assert environment_state_coords(gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)])) is None


def test_state_coords_must_have_one_value_per_state():
    environment = pointmass(**SMALL_KWARGS)
    samples = {"constraints": np.zeros((1, 2, 25), np.int32), "penalty": np.zeros((1, 2), np.float32)}
    with pytest.raises(ValueError, match=r"state_coords\['x'\] must have shape \(25,\)"):
        samples_to_datatree(samples, grid_shape=(5, 5), state_coords={"x": environment.positions[:5, 0]})
    with pytest.raises(ValueError, match="'row'"):
        samples_to_datatree(samples, grid_shape=(5, 5), state_coords={"row": environment.positions[:, 0]})
