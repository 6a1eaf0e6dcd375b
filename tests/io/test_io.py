"""File formats: ENV.json, DEMOS.csv, POSTERIOR.nc and atomic writes."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from bicrl.analysis.convert import samples_to_datatree
from bicrl.io import (
    ENVIRONMENT_FORMATS,
    atomic_write,
    environment_from_spec,
    grid_shape_of_posterior,
    load_environment_spec,
    posterior_attributes,
    read_demonstrations,
    read_environment,
    read_posterior,
    write_demonstrations,
    write_environment_spec,
    write_posterior,
)
from bicrl.io.atomic_writes import WriteError
from bicrl.model.demonstrations import Demonstrations, make_demonstrations
from bicrl.model.gridworld import gridworld
from bicrl.model.mdp import mdp_from_dense

GRID_SPEC = {
    "type": "gridworld",
    "rows": 3,
    "cols": 4,
    "goal": [[0, 0]],
    "start": [[2, 3]],
    "slip": 0.1,
    "gamma": 0.9,
    "living_reward": -1.0,
    "goal_reward": 2.0,
    "true_constraints": [[1, 1], [1, 2]],
    "true_penalty": -10.0,
}

# Three states in a row: 0 - 1 - 2, state 0 terminal; actions 0 "left", 1 "right".
TRANSITIONS = [
    [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
    [[1.0, 0.0, 0.0], [0.0, 0.2, 0.8]],
    [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
]
TABULAR_SPEC = {
    "type": "tabular",
    "transitions": TRANSITIONS,
    "rewards": [1.0, -1.0, -1.0],
    "terminal": [0],
    "start": [2],
    "gamma": 0.9,
    "true_constraints": [1],
    "true_penalty": -5.0,
}


def write_json(path, spec):
    """Write a spec as JSON, NaN and inf allowed (to test that the reader refuses them)."""
    path.write_text(json.dumps(spec))
    return path


def assert_same_mdp(a, b):
    for field in a._fields:
        np.testing.assert_array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field)), err_msg=field)


@pytest.fixture
def grid_environment():
    return gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, true_constraints=[(1, 1)], true_penalty=-10.0)


@pytest.fixture
def tabular_environment(tmp_path):
    return read_environment(write_json(tmp_path / "tabular.json", TABULAR_SPEC))


# --------------------------------------------------------------------------- ENV.json


def test_gridworld_round_trip(tmp_path):
    path = write_environment_spec(tmp_path / "env.json", GRID_SPEC)
    assert load_environment_spec(path) == GRID_SPEC
    environment = read_environment(path)
    expected = gridworld(
        3,
        4,
        goal=[(0, 0)],
        start=[(2, 3)],
        slip=0.1,
        gamma=0.9,
        true_constraints=[(1, 1), (1, 2)],
        true_penalty=-10.0,
    )
    assert_same_mdp(environment.mdp, expected.mdp)
    np.testing.assert_array_equal(environment.start_states, expected.start_states)
    np.testing.assert_array_equal(environment.true_constraints, expected.true_constraints)
    assert environment.grid_shape == (3, 4)
    assert environment.true_penalty == -10.0


def test_gridworld_optional_keys_take_the_builder_defaults(tmp_path):
    spec = {"type": "gridworld", "rows": 2, "cols": 2, "goal": [[0, 0]], "start": [[1, 1]]}
    environment = read_environment(write_json(tmp_path / "env.json", spec))
    assert_same_mdp(environment.mdp, gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)]).mdp)
    assert environment.true_constraints is None
    assert environment.true_penalty is None


def test_tabular_round_trip_with_nested_list(tmp_path):
    path = write_environment_spec(tmp_path / "env.json", TABULAR_SPEC)
    environment = read_environment(path)
    expected = mdp_from_dense(np.array(TRANSITIONS), TABULAR_SPEC["rewards"], [0], 0.9)
    assert_same_mdp(environment.mdp, expected)
    assert environment.grid_shape is None
    np.testing.assert_array_equal(environment.start_states, [2])
    np.testing.assert_array_equal(environment.true_constraints, [False, True, False])
    assert environment.true_penalty == -5.0


def test_tabular_transitions_from_npy_relative_to_the_json_folder(tmp_path, monkeypatch):
    folder = tmp_path / "envs"
    (folder / "arrays").mkdir(parents=True)
    np.save(folder / "arrays" / "p.npy", np.array(TRANSITIONS))
    spec = {**TABULAR_SPEC, "transitions": "arrays/p.npy"}
    monkeypatch.chdir(tmp_path)  # the path must resolve against the JSON file, not the working directory
    environment = read_environment(write_json(folder / "env.json", spec))
    assert_same_mdp(environment.mdp, read_environment(write_json(tmp_path / "list.json", TABULAR_SPEC)).mdp)


def test_environment_types_are_dispatched_through_a_table():
    assert {"gridworld", "tabular"} <= set(ENVIRONMENT_FORMATS)
    for form in ENVIRONMENT_FORMATS.values():
        assert not set(form.required) & set(form.optional)


NAN = float("nan")
INF = float("inf")

BAD_GRID = [
    ({"slipp": 0.1}, "slipp"),
    ({"rows": None}, "rows"),
    ({"rows": "3"}, "rows"),
    ({"rows": 3.0}, "rows"),
    ({"rows": True}, "rows"),
    ({"cols": 0}, "cols"),
    ({"gamma": 1.0}, "gamma"),
    ({"gamma": 0.0}, "gamma"),
    ({"gamma": NAN}, "gamma"),
    ({"gamma": "0.9"}, "gamma"),
    ({"slip": 1.5}, "slip"),
    ({"living_reward": INF}, "living_reward"),
    ({"goal_reward": NAN}, "goal_reward"),
    ({"goal": [[5, 5]]}, "goal"),
    ({"goal": [[0]]}, "goal"),
    ({"goal": []}, "goal"),
    ({"start": [[0, -1]]}, "start"),
    ({"start": [[0.0, 1.0]]}, "start"),
    ({"start": [[NAN, 1]]}, "start"),
    ({"true_constraints": [[3, 0]]}, "true_constraints"),
    ({"true_constraints": 4}, "true_constraints"),
    ({"true_penalty": 1.0}, "true_penalty"),
    ({"true_penalty": NAN}, "true_penalty"),
    ({"type": "maze"}, "type"),
    ({"type": 3}, "type"),
]


@pytest.mark.parametrize(("change", "key"), BAD_GRID)
def test_bad_gridworld_raises_naming_file_and_key(tmp_path, change, key):
    spec = {**GRID_SPEC, **change}
    spec = {name: value for name, value in spec.items() if value is not None}
    path = write_json(tmp_path / "env.json", spec)
    with pytest.raises(ValueError, match=key) as info:
        read_environment(path)
    assert str(info.value).startswith(f"{path}: {key}:")


def test_missing_type_is_named(tmp_path):
    spec = {name: value for name, value in GRID_SPEC.items() if name != "type"}
    with pytest.raises(ValueError, match="type: missing"):
        read_environment(write_json(tmp_path / "env.json", spec))


BAD_TABULAR = [
    ({"transitions": [[[1.0, 0.0]], [[1.0]]]}, "transitions"),  # ragged
    ({"transitions": [[1.0, 0.0], [0.0, 1.0]]}, "transitions"),  # 2-D
    ({"transitions": [[[1.0, 0.0]], [[0.0, 1.0]], [[0.0, 1.0]]]}, "transitions"),  # (3, 1, 2)
    ({"transitions": [[[1.0, 0.0, 0.0]]] * 2 + [[[0.0, 1.5, -0.5]]]}, "transitions"),  # outside [0, 1]
    ({"transitions": [[[1.0, 0.0, 0.0]]] * 2 + [[[0.0, 0.5, 0.4]]]}, "transitions"),  # row sum 0.9
    ({"transitions": [[[1.0, 0.0, 0.0]]] * 2 + [[[0.0, NAN, 1.0]]]}, "transitions"),
    ({"transitions": [[["a", 0.0, 0.0]]] * 3}, "transitions"),
    ({"transitions": "missing.npy"}, "transitions"),
    ({"transitions": "p.csv"}, "transitions"),
    ({"transitions": 3}, "transitions"),
    ({"rewards": [1.0, -1.0]}, "rewards"),
    ({"rewards": [1.0, NAN, -1.0]}, "rewards"),
    ({"rewards": [1.0, "x", -1.0]}, "rewards"),
    ({"terminal": [3]}, "terminal"),
    ({"terminal": [0.0]}, "terminal"),
    ({"start": [-1]}, "start"),
    ({"start": []}, "start"),
    ({"gamma": None}, "gamma"),
    ({"gamma": 1.5}, "gamma"),
    ({"true_constraints": [7]}, "true_constraints"),
    ({"true_penalty": INF}, "true_penalty"),
    ({"rows": 3}, "rows"),  # a gridworld key is unknown here
]


@pytest.mark.parametrize(("change", "key"), BAD_TABULAR)
def test_bad_tabular_raises_naming_file_and_key(tmp_path, change, key):
    spec = {**TABULAR_SPEC, **change}
    spec = {name: value for name, value in spec.items() if value is not None}
    path = write_json(tmp_path / "env.json", spec)
    with pytest.raises(ValueError, match=key) as info:
        read_environment(path)
    assert str(info.value).startswith(f"{path}: {key}:")


def test_npy_of_strings_is_refused(tmp_path):
    np.save(tmp_path / "p.npy", np.array([["a"]]))
    with pytest.raises(ValueError, match="transitions"):
        read_environment(write_json(tmp_path / "env.json", {**TABULAR_SPEC, "transitions": "p.npy"}))


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('{"type": "gridworld", "rows": 3,', "invalid JSON"),
        ("[1, 2]", "JSON object"),
        ('{"type": "gridworld", "rows": 3, "rows": 4}', "rows: duplicate key"),
        ("", "invalid JSON"),
    ],
)
def test_malformed_json_names_the_file(tmp_path, text, match):
    path = tmp_path / "env.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as info:
        read_environment(path)
    assert str(path) in str(info.value)


def test_non_utf8_json_and_missing_file(tmp_path):
    path = tmp_path / "env.json"
    path.write_bytes(b'{"type":\n "\xff"}')
    with pytest.raises(ValueError, match="line 2: not valid UTF-8"):
        read_environment(path)
    with pytest.raises(ValueError, match="cannot read"):
        read_environment(tmp_path / "absent.json")


def test_write_environment_spec_validates_before_writing(tmp_path):
    path = tmp_path / "env.json"
    with pytest.raises(ValueError, match="gamma"):
        write_environment_spec(path, {**GRID_SPEC, "gamma": 2.0})
    assert not path.exists()


def test_environment_from_spec_names_its_source():
    with pytest.raises(ValueError, match="^mine: rows:"):
        environment_from_spec({**GRID_SPEC, "rows": -1}, source="mine")


# --------------------------------------------------------------------------- DEMOS.csv


def demos_of(environment, state, action, trajectory=None):
    return make_demonstrations(
        state, action, trajectory, n_states=environment.mdp.n_states, n_actions=environment.mdp.n_actions
    )


def assert_same_demos(a: Demonstrations, b: Demonstrations):
    for field in a._fields:
        np.testing.assert_array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field)), err_msg=field)


def test_state_action_form_without_trajectory(tmp_path, tabular_environment):
    path = tmp_path / "demos.csv"
    path.write_text("state,action\n2,0\n1,0\n\n")
    assert_same_demos(read_demonstrations(path, tabular_environment), demos_of(tabular_environment, [2, 1], [0, 0]))


def test_row_col_form_with_trajectory_in_any_column_order(tmp_path, grid_environment):
    path = tmp_path / "demos.csv"
    path.write_bytes(b"\xef\xbb\xbftrajectory, row ,col,action\r\n0,2,2,0\r\n0,1,2,2\r\n1,2,2,2\r\n")
    expected = demos_of(grid_environment, [8, 5, 8], [0, 2, 2], [0, 0, 1])
    assert_same_demos(read_demonstrations(path, grid_environment), expected)


def test_state_action_form_is_accepted_for_a_gridworld(tmp_path, grid_environment):
    path = tmp_path / "demos.csv"
    path.write_text("state,action,trajectory\n8,0,0\n5,2,0\n")
    assert_same_demos(read_demonstrations(path, grid_environment), demos_of(grid_environment, [8, 5], [0, 2]))


@pytest.mark.parametrize("kind", ["grid", "tabular"])
def test_write_read_round_trip(tmp_path, kind, grid_environment, tabular_environment):
    environment = grid_environment if kind == "grid" else tabular_environment
    demonstrations = demos_of(environment, [2, 1, 2], [1, 0, 0], [0, 0, 3])
    path = write_demonstrations(tmp_path / "demos.csv", demonstrations, environment)
    header = path.read_text().splitlines()[0]
    assert header == ("row,col,action,trajectory" if kind == "grid" else "state,action,trajectory")
    assert_same_demos(read_demonstrations(path, environment), demonstrations)


def test_write_refuses_demonstrations_of_another_environment(tmp_path, tabular_environment, grid_environment):
    demonstrations = demos_of(grid_environment, [8], [3])
    with pytest.raises(ValueError, match="state"):
        write_demonstrations(tmp_path / "demos.csv", demonstrations, tabular_environment)
    assert not (tmp_path / "demos.csv").exists()


BAD_DEMOS = [
    (b"", "line 1: the file is empty"),
    (b"\n\n", "line 1: the file is empty"),
    (b"state,action\n", "line 2: no state-action pairs"),
    (b"state,act\n1,0\n", "line 1: header"),
    (b"state,action,reward\n1,0,3\n", "line 1: header"),
    (b"state,action,state\n1,0,1\n", "line 1: column 'state' appears twice"),
    (b"row,col,action\n0,1,0\n", "line 1: row,col columns need a gridworld"),
    (b"state,action\n1,0\n1.5,0\n", "line 3: state must be an integer"),
    (b"state,action\n1,0\n1,abc\n", "line 3: action must be an integer"),
    (b"state,action\n1,0\n1,\n", "line 3: action must be an integer"),
    (b"state,action\n1,0\n1,1_0\n", "line 3: action must be an integer"),
    (b"state,action\n1,0\n\n3,0\n", "line 4: state 3 out of range"),
    (b"state,action\n-1,0\n", "line 2: state -1 out of range"),
    (b"state,action\n1,2\n", "line 2: action 2 out of range"),
    (b"state,action,trajectory\n1,0,-1\n", "line 2: trajectory -1 out of range"),
    (b"state,action\n1,0,0\n", "line 2: expected 2 cells"),
    (b"state,action\n1,0\n2,\xff\n", "line 3: not valid UTF-8"),
    (b'state,action\n"1,0\n', "malformed CSV"),
]


@pytest.mark.parametrize(("content", "match"), BAD_DEMOS)
def test_bad_demonstrations_name_file_and_line(tmp_path, tabular_environment, content, match):
    path = tmp_path / "demos.csv"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=match) as info:
        read_demonstrations(path, tabular_environment)
    assert str(info.value).startswith(f"{path}: line ")


@pytest.mark.parametrize(
    ("content", "match"),
    [(b"row,col,action\n3,0,0\n", "line 2: row 3 out of range"), (b"row,col,action\n0,0,4\n", "line 2: action 4")],
)
def test_bad_grid_demonstrations(tmp_path, grid_environment, content, match):
    path = tmp_path / "demos.csv"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=match):
        read_demonstrations(path, grid_environment)


def test_missing_demonstrations_file(tmp_path, grid_environment):
    with pytest.raises(ValueError, match="cannot read"):
        read_demonstrations(tmp_path / "absent.csv", grid_environment)


# --------------------------------------------------------------------------- atomic writes


def test_atomic_write_replaces_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("old")
    atomic_write(path, lambda temporary: temporary.write_text("new"))
    assert path.read_text() == "new"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_atomic_write_gives_a_new_file_the_usual_mode(tmp_path):
    path = atomic_write(tmp_path / "out.txt", lambda temporary: temporary.write_text("x"))
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


# A writer's own error comes back as a WriteError (an OSError) naming the output; Ctrl-C as itself.
@pytest.mark.parametrize(
    ("error", "raised"), [(RuntimeError("disk full"), WriteError), (KeyboardInterrupt(), KeyboardInterrupt)]
)
def test_atomic_write_failure_leaves_the_existing_file_untouched(tmp_path, error, raised):
    path = tmp_path / "out.txt"
    path.write_bytes(b"precious")

    def write(temporary):
        temporary.write_text("half-written")
        raise error

    with pytest.raises(raised):
        atomic_write(path, write)
    assert path.read_bytes() == b"precious"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_atomic_write_keeps_the_suffix_and_needs_the_folder(tmp_path):
    suffixes = []
    atomic_write(tmp_path / "posterior.nc", lambda temporary: (suffixes.append(temporary.suffix), temporary.touch()))
    assert suffixes == [".nc"]
    with pytest.raises(FileNotFoundError):
        atomic_write(tmp_path / "absent" / "out.txt", lambda temporary: temporary.write_text("x"))


# --------------------------------------------------------------------------- POSTERIOR.nc


def small_tree(grid_shape=(2, 3), attrs=None):
    rng = np.random.default_rng(0)
    n_states = 4 if grid_shape is None else int(np.prod(grid_shape))
    samples = {
        "constraints": rng.integers(0, 2, size=(2, 5, n_states)).astype(np.int32),
        "penalty": rng.uniform(-30, 0, size=(2, 5)).astype(np.float32),
    }
    sample_stats = {"lp": rng.normal(size=(2, 5)), "acceptance_rate": rng.uniform(size=(2, 5))}
    map_estimate = {"constraints": samples["constraints"][:, 0], "penalty": samples["penalty"][:, 0], "lp": np.zeros(2)}
    return samples_to_datatree(samples, sample_stats, map_estimate, grid_shape, attrs)


def test_posterior_round_trip(tmp_path):
    attrs = posterior_attributes(
        sampler="gridwalk",
        settings={"steps": 5, "penalty_prior": "Uniform(-30, 0)", "flag": True},
        seed=3,
        grid_shape=(2, 3),
        n_states=6,
    )
    tree = small_tree(attrs=attrs)
    path = write_posterior(tmp_path / "posterior.nc", tree)
    assert os.listdir(tmp_path) == ["posterior.nc"]
    back = read_posterior(path)
    np.testing.assert_array_equal(back["posterior"]["constraints"].values, tree["posterior"]["constraints"].values)
    np.testing.assert_array_equal(back["posterior"]["penalty"].values, tree["posterior"]["penalty"].values)
    assert back.attrs["sampler"] == "gridwalk"
    assert back.attrs["penalty_prior"] == "Uniform(-30, 0)"
    assert back.attrs["flag"] == 1
    assert back.attrs["bicrl_version"]
    assert grid_shape_of_posterior(back) == (2, 3)


def test_grid_shape_without_attributes():
    assert grid_shape_of_posterior(small_tree()) == (2, 3)
    assert grid_shape_of_posterior(small_tree(grid_shape=None)) is None


def test_posterior_attributes_refuse_non_netcdf_values():
    with pytest.raises(ValueError, match="'priors'"):
        posterior_attributes(sampler="gridwalk", settings={"priors": [1, 2]}, seed=0)


def test_read_posterior_errors_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        read_posterior(tmp_path / "absent.nc")
    garbage = tmp_path / "garbage.nc"
    garbage.write_text("not netcdf")
    with pytest.raises(ValueError, match="garbage.nc"):
        read_posterior(garbage)
