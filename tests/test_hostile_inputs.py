"""Hostile and malformed input: property-based tests (hypothesis) of every reader and constructor.

Each property feeds one reader or constructor arbitrary and adversarial input (wrong types,
missing and unknown keys, out-of-range ids, NaN/inf, probabilities outside [0, 1], rows not
summing to 1, empty files, huge numbers, non-UTF-8 bytes, wrong CSV headers) and checks that
the outcome is one of two things only:

- a ``ValueError`` whose message names the field (the file and key or line, or the
  argument), or
- a valid object (the invariants the rest of bicrl relies on hold).

Anything else (another exception type, a warning, which pytest turns into an error, a
hang) fails the property. The command-line properties run :func:`bicrl.cli.main`
in-process with the sampler replaced by a stub, so that no example compiles anything, and
check a one-line error, exit status 2 and an untouched pre-existing output file.

Hypothesis runs derandomized (a fixed seed per test) with modest example counts, so CI is
reproducible and the file takes seconds. ``docs/troubleshooting.md`` lists the classes of
bad input and the messages they give.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np
import numpyro.distributions as dist
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpyro.infer.mcmc import MCMCKernel

from bicrl import cli
from bicrl.io import (
    ENVIRONMENT_FORMATS,
    read_demonstrations,
    read_environment,
    write_demonstrations,
    write_environment_spec,
)
from bicrl.io.positions import read_position_files
from bicrl.model import gridworld, make_demonstrations, mdp_from_dense, mdp_from_successors
from bicrl.model.likelihood import validate_beta
from bicrl.model.mdp import MAX_STATES, ROW_SUM_TOLERANCE
from bicrl.model.priors import parse_distribution, validate_constraint_prior, validate_penalty_prior
from bicrl.samplers import registry
from bicrl.samplers.run import run_kernel
from tests.cli_helpers import PAPER_RUN

# Derandomized: the same examples on every run (reproducible CI); no deadline (the first
# example of a test pays for imports and JAX's array set-up).
FAST = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
FEW = settings(FAST, max_examples=25)

NAN, INF = float("nan"), float("inf")
HUGE_INTEGERS = [10**400, -(10**400), 2**31, 2**31 - 1, 2**63, -(2**63), 2**53 + 1, 10**30]
HUGE_FLOATS = [1e308, -1e308, 1e39, -1e39, 3.5e38, 5e-324, -0.0]


@pytest.fixture(autouse=True, scope="module")
def float32():
    """JAX's default precision, whatever another test module did to the global flag.

    The float32 limits (numbers above 3.4e38, a gamma that rounds to 1) are part of what is tested.
    """
    with jax.enable_x64(False):
        yield


# --------------------------------------------------------------------------- strategies

json_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-5, max_value=12),
    st.sampled_from(HUGE_INTEGERS),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([NAN, INF, -INF, *HUGE_FLOATS, 0.5, 1.5, -0.5]),
    st.text(max_size=6),
)
json_values = st.recursive(
    json_scalars,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=4), children, max_size=3),
    max_leaves=8,
)
# Python objects a user might pass by mistake: JSON values plus arrays, bytes, tuples.
python_values = st.one_of(
    json_values,
    st.binary(max_size=4),
    st.tuples(st.integers(-3, 12), st.integers(-3, 12)),
    st.builds(np.asarray, st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4)),
)

GRID_SPEC = {
    "type": "gridworld",
    "rows": 3,
    "cols": 3,
    "goal": [[0, 0]],
    "start": [[2, 2]],
    "slip": 0.1,
    "gamma": 0.9,
    "living_reward": -1.0,
    "goal_reward": 2.0,
    "true_constraints": [[1, 1]],
    "true_penalty": -8.0,
}
TABULAR_SPEC = {
    "type": "tabular",
    "transitions": [
        [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
        [[1.0, 0.0, 0.0], [0.0, 0.2, 0.8]],
        [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    ],
    "rewards": [1.0, -1.0, -1.0],
    "terminal": [0],
    "start": [2],
    "gamma": 0.9,
    "true_constraints": [1],
    "true_penalty": -5.0,
}
POINTMASS_SPEC = {"type": "pointmass", "n_grid": 5, "speeds": [0.25, 0.5], "goal_radius": 0.3}
BASE_SPECS = {"gridworld": GRID_SPEC, "tabular": TABULAR_SPEC, "pointmass": POINTMASS_SPEC}
# Cover every format the reader knows (the point-mass form is newer than this suite).
FORMATS = [kind for kind in BASE_SPECS if kind in ENVIRONMENT_FORMATS]


@contextlib.contextmanager
def scratch_folder():
    """A fresh folder per example (pytest's tmp_path is one folder per test, not per example)."""
    with tempfile.TemporaryDirectory(prefix="bicrl-hostile-") as name:
        yield Path(name)


def named_key(message: str, source: str) -> str:
    """The key named right after ``"<source>: "`` (up to the next ':' or space)."""
    assert message.startswith(f"{source}: "), message
    return re.split(r"[: ]", message[len(source) + 2 :], maxsplit=1)[0]


def assert_valid_environment(environment):
    """What the samplers rely on: finite arrays, stochastic rows, gamma in (0, 1), ids in range."""
    mdp = environment.mdp
    prob = np.asarray(mdp.prob, dtype=np.float64)
    next_state = np.asarray(mdp.next_state)
    terminal = np.asarray(mdp.terminal)
    assert np.all(np.isfinite(prob)) and np.all((prob >= 0) & (prob <= 1))
    assert np.all((next_state >= 0) & (next_state < mdp.n_states))
    row_sums = prob.sum(axis=-1)[~terminal]
    assert np.all(np.abs(row_sums - 1.0) <= ROW_SUM_TOLERANCE + 1e-6)
    assert np.all(np.isfinite(np.asarray(mdp.rewards)))
    assert 0.0 < float(mdp.gamma) < 1.0
    starts = np.asarray(environment.start_states)
    assert starts.size > 0 and np.all((starts >= 0) & (starts < mdp.n_states))
    if environment.true_penalty is not None:
        assert math.isfinite(environment.true_penalty) and environment.true_penalty <= 0


@st.composite
def mutated_specs(draw, kind):
    """A valid spec of ``kind`` with one key replaced, deleted, or one unknown key added."""
    spec = dict(BASE_SPECS[kind])
    form = ENVIRONMENT_FORMATS[kind]
    known = ["type", *form.required, *form.optional]
    action = draw(st.sampled_from(["replace", "replace", "replace", "delete", "add"]))
    if action == "replace":
        key = draw(st.sampled_from(known))
        spec[key] = draw(json_values)
    elif action == "delete":
        key = draw(st.sampled_from(["type", *form.required] or ["type"]))
        spec.pop(key, None)
    else:
        key = draw(st.text(min_size=1, max_size=8).filter(lambda name: name not in known))
        spec[key] = draw(json_values)
    return spec, key, action


# --------------------------------------------------------------------------- ENV.json


@pytest.mark.parametrize("kind", FORMATS)
@FAST
@given(data=st.data())
def test_env_json_mutations_end_in_a_named_error_or_a_valid_environment(kind, data):
    spec, key, action = data.draw(mutated_specs(kind))
    form = ENVIRONMENT_FORMATS[kind]
    with scratch_folder() as folder:
        path = folder / "env.json"
        path.write_text(json.dumps(spec))  # NaN and Infinity literals included: the reader must refuse them
        try:
            environment = read_environment(path)
        except ValueError as error:
            named = named_key(str(error), str(path))
            allowed = {"type", *form.required, *form.optional, key}
            if isinstance(spec.get("type"), str) and spec["type"] in ENVIRONMENT_FORMATS:
                allowed |= set(ENVIRONMENT_FORMATS[spec["type"]].optional)
                allowed |= set(ENVIRONMENT_FORMATS[spec["type"]].required)
            assert named in allowed, str(error)
            if action == "add":  # an unknown key is always the one reported
                assert named == key, str(error)
            assert "\n" not in str(error)
        else:
            assert action == "replace", spec  # deleting a required key or adding an unknown one must fail
            assert_valid_environment(environment)


@pytest.mark.parametrize("kind", FORMATS)
@FEW
@given(position=st.integers(min_value=0, max_value=400), garbage=st.binary(min_size=1, max_size=6))
def test_env_json_with_garbage_bytes_fails_naming_the_file(kind, position, garbage):
    text = json.dumps(BASE_SPECS[kind]).encode()
    position = min(position, len(text))
    with scratch_folder() as folder:
        path = folder / "env.json"
        path.write_bytes(text[:position] + garbage + text[position:])
        try:
            environment = read_environment(path)
        except ValueError as error:
            assert str(error).startswith(f"{path}: "), str(error)
        else:
            assert_valid_environment(environment)


@FEW
@given(content=st.binary(max_size=64))
def test_env_json_of_arbitrary_bytes_fails_naming_the_file(content):
    with scratch_folder() as folder:
        path = folder / "env.json"
        path.write_bytes(content)
        with pytest.raises(ValueError) as info:
            read_environment(path)
        assert str(info.value).startswith(f"{path}: ")


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("", "invalid JSON"),
        ("   \n", "invalid JSON"),
        ("[" * 100_000 + "]" * 100_000, "invalid JSON"),  # RecursionError inside json
        ('{"type": "gridworld", "rows": ' + "9" * 5000 + "}", "invalid JSON"),  # past int()'s digit limit
        ('{"type": "gridworld", "rows": 3, "rows": 3}', "rows: duplicate key"),
        (
            "\ufeff" + json.dumps({**TABULAR_SPEC, "transitions": "@"}).replace('"@"', "[" * 500 + "]" * 500),
            "transitions",
        ),  # parsed by json, then refused without a RecursionError
    ],
)
def test_pathological_json_texts(tmp_path, text, fragment):
    path = tmp_path / "env.json"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=re.escape(fragment)) as info:
        read_environment(path)
    assert str(info.value).startswith(f"{path}: ")


HUGE_ENV_VALUES = [
    ("gridworld", {"gamma": 10**400}, "gamma"),
    ("gridworld", {"slip": 10**400}, "slip"),
    ("gridworld", {"living_reward": 10**400}, "living_reward"),
    ("gridworld", {"living_reward": -1e300}, "living_reward"),  # V overflows float32
    ("gridworld", {"goal_reward": 1e38, "gamma": 0.999}, "goal_reward"),
    ("gridworld", {"true_penalty": -1e300}, "true_penalty"),
    ("gridworld", {"rows": 100_000, "cols": 100_000}, "rows"),  # 10^10 states: refused, not allocated
    ("gridworld", {"rows": 10**400}, "rows"),
    ("gridworld", {"gamma": 0.99999999}, "gamma"),  # rounds to 1 in float32: VI could never converge
    ("gridworld", {"goal": [[10**30, 0]]}, "goal"),
    ("tabular", {"rewards": [10**400, 1, 1]}, "rewards"),
    ("tabular", {"rewards": [1e300, 1, 1]}, "rewards"),
    (
        "tabular",
        {"transitions": [[[10**400, 0, 0], [1, 0, 0]], [[1, 0, 0], [0, 0.2, 0.8]], [[0, 1, 0], [0, 0, 1]]]},
        "transitions",
    ),
    ("tabular", {"terminal": [10**30]}, "terminal"),
    ("tabular", {"start": [2**63]}, "start"),
    ("tabular", {"transitions": [[[[1.0]]]]}, "transitions"),
    ("pointmass", {"n_grid": 10**6}, "n_grid"),
    ("pointmass", {"speeds": [10**400]}, "speeds"),
    ("pointmass", {"goal_reward": 10**400}, "goal_reward"),
]


@pytest.mark.parametrize(("kind", "change", "key"), HUGE_ENV_VALUES)
def test_huge_numbers_are_refused_naming_the_key(tmp_path, kind, change, key):
    if kind not in ENVIRONMENT_FORMATS:
        pytest.skip(f"no {kind!r} format")
    path = tmp_path / "env.json"
    path.write_text(json.dumps({**BASE_SPECS[kind], **change}))
    with pytest.raises(ValueError) as info:
        read_environment(path)
    assert named_key(str(info.value), str(path)) == key, str(info.value)


def test_transitions_npy_that_is_not_a_regular_file(tmp_path):
    (tmp_path / "p.npy").mkdir()
    path = tmp_path / "env.json"
    path.write_text(json.dumps({**TABULAR_SPEC, "transitions": "p.npy"}))
    with pytest.raises(ValueError, match="transitions: .* is not a regular file"):
        read_environment(path)


@st.composite
def transition_tensors(draw):
    """(S, A, S) tensors that are often almost right: a perturbed entry, a missing row mass, a bad shape."""
    n_states = draw(st.integers(1, 4))
    n_actions = draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    tensor = rng.dirichlet(np.ones(n_states), size=(n_states, n_actions))
    kind = draw(st.sampled_from(["valid", "entry", "scale", "shape"]))
    if kind == "entry":
        index = tuple(draw(st.integers(0, size - 1)) for size in tensor.shape)
        tensor[index] = draw(st.sampled_from([NAN, INF, -INF, -0.1, 1.5, 1e300, 0.5, 0.0]))
    elif kind == "scale":
        tensor[draw(st.integers(0, n_states - 1))] *= draw(st.sampled_from([0.0, 0.5, 0.999, 1.001, 2.0]))
    elif kind == "shape":
        tensor = tensor[..., : max(n_states - 1, 1)] if draw(st.booleans()) else tensor[:, :, None]
    return tensor


@FAST
@given(
    transitions=transition_tensors(),
    terminal=st.lists(st.integers(0, 3), max_size=2),
    gamma=st.sampled_from([0.9, 0.0, 1.0, NAN, 0.999]),
)
def test_tabular_transitions_end_in_a_named_error_or_a_stochastic_mdp(transitions, terminal, gamma):
    n_states = transitions.shape[0]
    spec = {
        "type": "tabular",
        "transitions": transitions.tolist(),
        "rewards": [-1.0] * n_states,
        "terminal": terminal,
        "start": [0],
        "gamma": gamma,
    }
    with scratch_folder() as folder:
        path = folder / "env.json"
        path.write_text(json.dumps(spec))
        try:
            environment = read_environment(path)
        except ValueError as error:
            assert named_key(str(error), str(path)) in {"transitions", "rewards", "terminal", "start", "gamma"}
        else:
            assert_valid_environment(environment)


@pytest.mark.parametrize("kind", FORMATS)
@FEW
@given(data=st.data())
def test_write_environment_spec_never_touches_the_existing_file_on_error(kind, data):
    spec, _, _ = data.draw(mutated_specs(kind))
    with scratch_folder() as folder:
        path = folder / "env.json"
        path.write_bytes(b"precious")
        try:
            write_environment_spec(path, spec)
        except ValueError:
            assert path.read_bytes() == b"precious"
            assert os.listdir(folder) == ["env.json"]


# --------------------------------------------------------------------------- DEMOS.csv

CSV_COLUMNS = ["state", "action", "row", "col", "trajectory", " state ", "Action", "reward", "", '"state"']
csv_cells = st.one_of(
    st.integers(-3, 12).map(str),
    st.sampled_from(["9" * 30, "9" * 5000, "0" * 5000 + "1", "1.5", "1e3", "nan", "inf", "1_0", "+2", " 3 ", "", "x"]),
    st.text(max_size=4),
)


@st.composite
def demonstration_csvs(draw):
    header = draw(
        st.one_of(
            st.sampled_from(["state,action", "row,col,action", "state,action,trajectory", "trajectory,row,col,action"]),
            st.lists(st.sampled_from(CSV_COLUMNS), max_size=4).map(",".join),
        )
    )
    n_columns = max(len(header.split(",")), 1)
    rows = draw(st.lists(st.lists(csv_cells, min_size=n_columns - 1, max_size=n_columns + 1), max_size=5))
    text = "\n".join([header, *(",".join(row) for row in rows)])
    content = text.encode("utf-8")
    tweak = draw(st.sampled_from(["none", "none", "bytes", "bom", "crlf", "quote"]))
    if tweak == "bytes":
        position = draw(st.integers(0, len(content)))
        content = content[:position] + draw(st.binary(min_size=1, max_size=3)) + content[position:]
    elif tweak == "bom":
        content = b"\xef\xbb\xbf" + content
    elif tweak == "crlf":
        content = content.replace(b"\n", b"\r\n")
    elif tweak == "quote":
        content = content + b'\n"1,'
    return content


@pytest.fixture(scope="module")
def grid_environment():
    return gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1)


@FAST
@given(content=demonstration_csvs())
def test_demos_csv_ends_in_a_line_numbered_error_or_valid_pairs(grid_environment, content):
    with scratch_folder() as folder:
        path = folder / "demos.csv"
        path.write_bytes(content)
        try:
            demonstrations = read_demonstrations(path, grid_environment)
        except ValueError as error:
            assert re.match(rf"{re.escape(str(path))}: line \d+: ", str(error)), str(error)
            assert "\n" not in str(error)
        else:
            state, action = np.asarray(demonstrations.state), np.asarray(demonstrations.action)
            assert state.size > 0 and state.shape == action.shape
            assert np.all((state >= 0) & (state < 9)) and np.all((action >= 0) & (action < 4))


@FEW
@given(content=st.binary(max_size=48))
def test_demos_csv_of_arbitrary_bytes(grid_environment, content):
    with scratch_folder() as folder:
        path = folder / "demos.csv"
        path.write_bytes(content)
        with pytest.raises(ValueError) as info:
            read_demonstrations(path, grid_environment)
        assert re.match(rf"{re.escape(str(path))}: line \d+: ", str(info.value)), str(info.value)


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (b"state,action\n" + b"9" * 5000 + b",0\n", "line 2: state"),
        (b"state,action\n" + b'"' + b"1" * 200_000 + b'",0\n', "line 2: malformed CSV"),
        (b"state,action\n1\x00,0\n", "line 2: state must be an integer"),
        ("state,action\n\u0661,0\n".encode(), "line 2: state must be an integer"),  # Arabic-Indic digit one
        ("state,action\n1,0\n".encode("utf-16"), "line 1: not valid UTF-8"),
        (b"\xef\xbb\xbf", "line 1: the file is empty"),
        (b"x,y\n0.1,0.2\n", "line 1: header must be"),
    ],
)
def test_pathological_demos(tmp_path, grid_environment, content, fragment):
    path = tmp_path / "demos.csv"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=re.escape(fragment)):
        read_demonstrations(path, grid_environment)


def test_leading_zeros_are_still_a_valid_id(tmp_path, grid_environment):
    path = tmp_path / "demos.csv"
    path.write_bytes(b"state,action\n" + b"0" * 5000 + b"8,0\n")  # more digits than int() takes
    assert np.asarray(read_demonstrations(path, grid_environment).state).tolist() == [8]


@FEW
@given(
    state=st.lists(st.integers(-3, 12), min_size=1, max_size=4),
    trajectory=st.one_of(st.none(), st.lists(st.sampled_from([0, 1, -1, 2**31, 2**40]), min_size=1, max_size=4)),
)
def test_write_demonstrations_never_touches_the_existing_file_on_error(grid_environment, state, trajectory):
    with scratch_folder() as folder:
        path = folder / "demos.csv"
        path.write_bytes(b"precious")
        try:
            demonstrations = make_demonstrations(state, [0] * len(state), trajectory, n_states=12, n_actions=4)
            write_demonstrations(path, demonstrations, grid_environment)
        except ValueError:
            assert path.read_bytes() == b"precious"
            assert os.listdir(folder) == ["demos.csv"]
        else:
            assert max(state) < 9 and min(state) >= 0


# --------------------------------------------------------------------------- position files

position_cells = st.one_of(
    st.floats(min_value=-0.5, max_value=1.5).map(repr),
    st.sampled_from(["0", "1", "0.5", "nan", "inf", "-inf", "1e400", "0_5", "x", "y", "", "1e-400", "9" * 5000]),
    st.text(max_size=3),
)


@st.composite
def position_files(draw):
    rows = draw(st.lists(st.lists(position_cells, min_size=1, max_size=3).map(",".join), max_size=5))
    if draw(st.booleans()):
        rows = [draw(st.sampled_from(["x,y", "X,Y", '"x","y"', "a,b", "y,x"])), *rows]
    content = "\n".join(rows).encode()
    if draw(st.booleans()):
        position = draw(st.integers(0, len(content)))
        content = content[:position] + draw(st.binary(min_size=1, max_size=3)) + content[position:]
    return content


@FAST
@given(content=position_files())
def test_position_files_end_in_a_line_numbered_error_or_positions_in_the_square(content):
    with scratch_folder() as folder:
        path = folder / "trajectory.csv"
        path.write_bytes(content)
        try:
            (positions,) = read_position_files(str(path))
        except ValueError as error:
            assert re.match(rf"{re.escape(str(path))}: line \d+: ", str(error)), str(error)
        else:
            assert positions.ndim == 2 and positions.shape[1] == 2 and positions.shape[0] >= 1
            assert np.all(np.isfinite(positions)) and np.all((positions >= 0) & (positions <= 1))


@pytest.mark.parametrize("argument", [None, 3, 2.5, [None], [b"x"], object()])
def test_position_file_arguments_of_the_wrong_type(argument):
    with pytest.raises(ValueError, match="pattern_or_paths|position file"):
        read_position_files(argument)


def test_position_underscores_are_not_numbers(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("x,y\n0_1,0.5\n")
    with pytest.raises(ValueError, match="line 2: expected two numbers"):
        read_position_files(str(path))


# --------------------------------------------------------------------------- Python constructors


def first_word(error: ValueError) -> str:
    return re.split(r"[: \[]", str(error), maxsplit=1)[0]


GRIDWORLD_ARGUMENTS = (
    "rows",
    "cols",
    "goal",
    "start",
    "slip",
    "gamma",
    "living_reward",
    "goal_reward",
    "true_constraints",
    "true_penalty",
)
GRIDWORLD_VALID = {
    "rows": 3,
    "cols": 3,
    "goal": [(0, 0)],
    "start": [(2, 2)],
    "slip": 0.1,
    "gamma": 0.9,
    "living_reward": -1.0,
    "goal_reward": 2.0,
    "true_constraints": [(1, 1)],
    "true_penalty": -8.0,
}


@FAST
@given(name=st.sampled_from(GRIDWORLD_ARGUMENTS), value=python_values)
def test_gridworld_arguments(name, value):
    try:
        environment = gridworld(**{**GRIDWORLD_VALID, name: value})
    except ValueError as error:
        assert first_word(error) in GRIDWORLD_ARGUMENTS, str(error)
        assert first_word(error) == name or name in ("rows", "cols"), str(error)  # rows/cols move the cells off
    else:
        assert_valid_environment(environment)


def test_gridworld_refuses_a_grid_too_large_to_build():
    with pytest.raises(ValueError, match="rows \\* cols must be at most"):
        gridworld(10**9, 10, goal=[(0, 0)], start=[(1, 1)])
    assert MAX_STATES >= 4096 * 4096


MDP_ARGUMENTS = ("next_state", "prob", "rewards", "terminal", "gamma")


@FAST
@given(name=st.sampled_from(MDP_ARGUMENTS), value=python_values)
def test_mdp_from_successors_arguments(name, value):
    valid = {
        "next_state": [[[1], [0]], [[0], [1]]],
        "prob": [[[1.0], [1.0]], [[1.0], [1.0]]],
        "rewards": [0.0, -1.0],
        "terminal": [0],
        "gamma": 0.9,
    }
    try:
        mdp = mdp_from_successors(**{**valid, name: value})
    except ValueError as error:
        assert first_word(error) in MDP_ARGUMENTS, str(error)
    else:
        assert np.all(np.isfinite(np.asarray(mdp.prob))) and 0 < float(mdp.gamma) < 1


@FAST
@given(transitions=transition_tensors(), rewards=python_values, gamma=python_values)
def test_mdp_from_dense_arguments(transitions, rewards, gamma):
    n_states = transitions.shape[0]
    rewards = rewards if not isinstance(rewards, bool) else [-1.0] * n_states
    for arguments in ((transitions, [-1.0] * n_states, [], 0.9), (transitions, rewards, [], gamma)):
        try:
            mdp = mdp_from_dense(*arguments)
        except ValueError as error:
            assert first_word(error) in {"transitions", "prob", "rewards", "terminal", "gamma"}, str(error)
        else:
            assert np.all(np.isfinite(np.asarray(mdp.rewards))) and 0 < float(mdp.gamma) < 1


DEMONSTRATION_ARGUMENTS = ("state", "action", "trajectory", "n_states", "n_actions")


@FAST
@given(name=st.sampled_from(DEMONSTRATION_ARGUMENTS), value=python_values)
def test_make_demonstrations_arguments(name, value):
    arguments = {"state": [0, 1, 2], "action": [0, 1, 0], "trajectory": [0, 0, 1], "n_states": 3, "n_actions": 2}
    arguments[name] = value
    try:
        demonstrations = make_demonstrations(**arguments)
    except ValueError as error:
        assert first_word(error) in {*DEMONSTRATION_ARGUMENTS, "demonstrations"}, str(error)
    else:
        state = np.asarray(demonstrations.state)
        assert state.size > 0 and np.all((state >= 0) & (state < arguments["n_states"]))
        assert np.all((np.asarray(demonstrations.action) >= 0) & (np.asarray(demonstrations.action) < 2))


DISTRIBUTION_NAMES = [
    "Uniform",
    "TruncatedNormal",
    "Normal",
    "Beta",
    "Bernoulli",
    "Exponential",
    "HalfNormal",
    "Delta",
    "Foo",
    "constraints",
    "__import__",
    "print",
]
prior_arguments = st.one_of(
    st.integers(-40, 5).map(str),
    st.sampled_from(
        [
            "1e39",
            "-1e39",
            "1e-45",
            "-1e308",
            "1e400",
            "nan",
            "0",
            "-0.0",
            "high=0",
            "high=1",
            "low=-5",
            "low=-5",
            "loc=-10",
            "scale=1e-45",
            "probs=0.3",
            "logits=1e39",
            "x",
            "'a'",
            "*[1]",
            "**{}",
            "validate_args=False",
            "(",
            "9" * 5000,
        ]
    ),
)
prior_texts = st.one_of(
    st.builds(
        lambda name, args: f"{name}({', '.join(args)})",
        st.sampled_from(DISTRIBUTION_NAMES),
        st.lists(prior_arguments, max_size=3),
    ),
    st.text(max_size=12),
    st.sampled_from(["(" * 300 + ")" * 300, "Uniform(-30, 0); 1", "Uniform(-30, 0)\x00", "lambda: 0", ""]),
)


@FAST
@given(text=prior_texts)
def test_penalty_prior_strings_end_in_a_named_error_or_a_usable_prior(text):
    try:
        prior = validate_penalty_prior(parse_distribution(text, "--penalty-prior"), "--penalty-prior")
    except ValueError as error:
        assert str(error).startswith("--penalty-prior"), str(error)
    else:
        draws = prior.sample(jax.random.key(1), (64,))
        assert np.all(np.asarray(draws) <= 0)
        assert np.all(np.isfinite(np.asarray(prior.log_prob(draws))))


@FEW
@given(text=prior_texts)
def test_constraint_prior_strings_end_in_a_named_error_or_a_bernoulli_or_beta(text):
    try:
        prior = validate_constraint_prior(parse_distribution(text, "--constraint-prior"), "--constraint-prior")
    except ValueError as error:
        assert str(error).startswith("--constraint-prior"), str(error)
    else:
        assert isinstance(prior, (dist.BernoulliProbs, dist.Beta))


class _StubReachedError(Exception):
    """Raised by a stub where real work (compilation, sampling) would begin."""


class _StubKernel(MCMCKernel):
    """A kernel whose ``init`` stops the run: anything before it is host-side validation."""

    sample_field = "z"

    @property
    def model(self):
        return None

    def init(self, *args, **kwargs):
        raise _StubReachedError

    def sample(self, state, model_args, model_kwargs):
        raise _StubReachedError


@pytest.fixture(scope="module")
def run_data(grid_environment):
    demonstrations = make_demonstrations([8, 5, 4], [0, 0, 2], None, n_states=9, n_actions=4)
    return grid_environment.mdp, demonstrations


# beta is validated by run.py's model_keyword_arguments (validate_beta): see test_run_kernel_validation_gaps.
RUN_ARGUMENTS = (
    "seed",
    "num_samples",
    "num_warmup",
    "num_chains",
    "penalty_prior",
    "constraint_prior",
    "demonstrations",
)
run_values = st.one_of(
    python_values,
    st.sampled_from(
        [
            dist.Normal(0.0, 1.0),
            dist.Uniform(-10.0, 5.0),
            dist.Poisson(1.0),
            dist.Bernoulli(1.5, validate_args=False),
            dist.Beta(1.0, 2.0),
            dist.Uniform(-10.0, 0.0),
            "Uniform(-30, 0)",
            1e39,
            2**32,
            -1,
        ]
    ),
)


@FAST
@given(name=st.sampled_from(RUN_ARGUMENTS), value=run_values)
def test_run_validation_comes_before_any_compilation(run_data, name, value):
    mdp, demonstrations = run_data
    arguments = {"demonstrations": demonstrations, "seed": 0, "num_samples": 10}
    arguments[name] = value
    demonstrations = arguments.pop("demonstrations")
    try:
        run_kernel(_StubKernel(), mdp, demonstrations, **arguments)
    except _StubReachedError:
        pass  # valid input: the run got as far as the kernel's init
    except ValueError as error:
        message = str(error)
        fields = {*RUN_ARGUMENTS, "state", "action", "trajectory"}
        assert first_word(error) in fields, message


# --------------------------------------------------------------------------- the command line


def assert_one_line_error(status, err):
    assert status == 2, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("bicrl: error: ")
    assert "Traceback" not in err
    return lines[0]


@contextlib.contextmanager
def no_work():
    """Replace sampling and simulation by stubs raising _StubReachedError (the input was valid)."""

    def refuse(*args, **kwargs):
        raise _StubReachedError

    import bicrl.model.demonstrations as demonstrations_module

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(registry, "run_sampler", refuse)
        patch.setattr(demonstrations_module, "simulate_boltzmann_demonstrations", refuse)
        yield


def run_cli(argv):
    """``main(argv)`` -> (status or None where a stub was reached, stderr)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            status = cli.main([str(arg) for arg in argv])
        except _StubReachedError:
            status = None
    return status, err.getvalue()


GOOD_DEMOS = b"row,col,action\n2,2,0\n1,2,2\n"


@st.composite
def cli_files(draw):
    """(env bytes, demos bytes, which one is hostile)."""
    which = draw(st.sampled_from(["env", "demos"]))
    if which == "env":
        spec, _, _ = draw(mutated_specs("gridworld"))
        env = json.dumps(spec).encode() if draw(st.integers(0, 5)) else draw(st.binary(max_size=20))
        return env, GOOD_DEMOS, which
    return json.dumps(GRID_SPEC).encode(), draw(demonstration_csvs()), which


@FEW
@given(files=cli_files())
def test_cli_infer_with_hostile_files(files):
    env_bytes, demos_bytes, which = files
    with scratch_folder() as folder, no_work():
        env, demos, out = folder / "env.json", folder / "demos.csv", folder / "posterior.nc"
        env.write_bytes(env_bytes)
        demos.write_bytes(demos_bytes)
        out.write_bytes(b"precious")
        status, err = run_cli(["infer", *PAPER_RUN, "--env", env, "--demos", demos, "--out", out])
        if status is not None:
            line = assert_one_line_error(status, err)
            assert str(env if which == "env" else demos) in line or str(env) in line, line
        assert out.read_bytes() == b"precious"
        assert sorted(os.listdir(folder)) == ["demos.csv", "env.json", "posterior.nc"]


INFER_OPTIONS = [
    "--steps",
    "--warmup",
    "--chains",
    "--seed",
    "--beta",
    "--flip-ratio",
    "--step-size",
    "--penalty-prior",
    "--constraint-prior",
    "--init",
    "--sampler",
]
option_values = st.one_of(
    st.integers(-3, 5).map(str),
    st.sampled_from(
        [
            "0",
            "-1",
            "nan",
            "inf",
            "1e400",
            "1e39",
            str(2**32),
            str(10**12),
            "9" * 5000,
            "",
            "x",
            "1.5",
            "Uniform(-30, 0)",
            "Uniform(-1e39, 0)",
            "Normal(0, 1)",
            "Beta(1, 1)",
            "Bernoulli(2)",
            "TruncatedNormal(100, 1, high=0)",
            "all_off",
            "nuts",
            "--out",
        ]
    ),
    st.text(max_size=5),
)


@FAST
@given(option=st.sampled_from(INFER_OPTIONS), value=option_values)
def test_cli_infer_with_hostile_options(option, value):
    with scratch_folder() as folder, no_work():
        env, demos, out = folder / "env.json", folder / "demos.csv", folder / "posterior.nc"
        env.write_text(json.dumps(GRID_SPEC))
        demos.write_bytes(GOOD_DEMOS)
        out.write_bytes(b"precious")
        status, err = run_cli(["infer", *PAPER_RUN, "--env", env, "--demos", demos, "--out", out, option, value])
        if status is not None:
            line = assert_one_line_error(status, err)
            assert option in line or "argument" in line or "--out" in line, line
        assert out.read_bytes() == b"precious"
        assert sorted(os.listdir(folder)) == ["demos.csv", "env.json", "posterior.nc"]


SIMULATE_OPTIONS = ["--trajectories", "--beta", "--seed", "--max-length"]


@FEW
@given(option=st.sampled_from(SIMULATE_OPTIONS), value=option_values)
def test_cli_simulate_with_hostile_options(option, value):
    with scratch_folder() as folder, no_work():
        env, out = folder / "env.json", folder / "demos.csv"
        env.write_text(json.dumps(GRID_SPEC))
        out.write_bytes(b"precious")
        argv = {"--trajectories": "3", "--beta": "1", "--seed": "0", option: value}
        status, err = run_cli(["simulate", "--env", env, "--out", out, *sum(argv.items(), ())])
        if status is not None:
            line = assert_one_line_error(status, err)
            assert option in line or "argument" in line, line
        assert out.read_bytes() == b"precious"
        assert sorted(os.listdir(folder)) == ["demos.csv", "env.json"]


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["infer", *PAPER_RUN, "--steps", str(10**11)], "--steps: "),
        (["infer", *PAPER_RUN, "--chains", str(10**9)], "--steps: "),
        (["simulate", "--trajectories", str(10**10)], "--trajectories: "),
        (["simulate", "--max-length", str(10**10)], "--trajectories: "),
    ],
)
def test_cli_refuses_runs_too_large_for_memory_before_any_work(tmp_path, argv, fragment):
    env, demos, out = tmp_path / "env.json", tmp_path / "demos.csv", tmp_path / "out"
    env.write_text(json.dumps(GRID_SPEC))
    demos.write_bytes(GOOD_DEMOS)
    out.write_bytes(b"precious")
    command, *options = argv
    files = ["--env", env, "--demos", demos] if command == "infer" else ["--env", env]
    defaults = [] if command == "infer" else ["--trajectories", "3", "--beta", "1", "--seed", "0"]
    with no_work():
        status, err = run_cli([command, *files, "--out", out, *defaults, *options])
    assert fragment in assert_one_line_error(status, err)
    assert out.read_bytes() == b"precious"


@pytest.mark.parametrize(("option", "value"), [("--beta", "1e39"), ("--step-size", "1e39"), ("--steps", "9" * 5000)])
def test_cli_numbers_beyond_float32_or_int_limits(tmp_path, option, value):
    env, demos, out = tmp_path / "env.json", tmp_path / "demos.csv", tmp_path / "posterior.nc"
    env.write_text(json.dumps(GRID_SPEC))
    demos.write_bytes(GOOD_DEMOS)
    with no_work():
        status, err = run_cli(["infer", *PAPER_RUN, "--env", env, "--demos", demos, "--out", out, option, value])
    line = assert_one_line_error(status, err)
    assert line.startswith(f"bicrl: error: {option}: ") and len(line) < 200, line
    assert not out.exists()


@FEW
@given(content=st.binary(max_size=64))
def test_cli_summarize_of_arbitrary_bytes(content):
    with scratch_folder() as folder:
        posterior = folder / "posterior.nc"
        posterior.write_bytes(content)
        status, err = run_cli(["summarize", posterior])
        assert str(posterior) in assert_one_line_error(status, err)
        assert posterior.read_bytes() == content


@pytest.mark.parametrize(
    ("name", "content", "fragment"),
    [
        ("env.json", b"\xff\xfe{}", "env.json: line 1: not valid UTF-8"),
        ("env.json", json.dumps({**GRID_SPEC, "gamma": 10**400}).encode(), "env.json: gamma: must be finite"),
        ("demos.csv", b"state,action\n" + b"9" * 5000 + b",0\n", "demos.csv: line 2: state"),
        ("demos.csv", b"state;action\n1;0\n", "demos.csv: line 1: header must be"),
    ],
)
def test_cli_subprocess_errors_are_one_line_and_leave_the_output(tmp_path, name, content, fragment):
    files = {"env.json": json.dumps(GRID_SPEC).encode(), "demos.csv": GOOD_DEMOS, name: content}
    for file_name, file_content in files.items():
        (tmp_path / file_name).write_bytes(file_content)
    out = tmp_path / "posterior.nc"
    out.write_bytes(b"precious")
    argv = ["infer", *PAPER_RUN, "--env", "env.json", "--demos", "demos.csv", "--out", "posterior.nc", "--steps", "5"]
    result = subprocess.run(
        [sys.executable, "-m", "bicrl.cli", *argv], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr.startswith("bicrl: error: ") and fragment in result.stderr, result.stderr
    assert out.read_bytes() == b"precious"
    assert sorted(os.listdir(tmp_path)) == ["demos.csv", "env.json", "posterior.nc"]


BAD_BETAS = [b"", "1", None, True, [1.0], np.ones(2), NAN, INF, -1.0, 1e39, 10**400, [[1.0], []]]


@pytest.mark.parametrize("beta", BAD_BETAS, ids=repr)
def test_beta_validation(beta):
    with pytest.raises(ValueError, match="^beta must be"):
        validate_beta(beta)


@pytest.mark.parametrize(
    ("name", "value"),
    [("beta", b""), ("beta", np.ones(2)), ("beta", 1e39), ("seed", 2**63), ("seed", 10**400)],
    ids=["beta-bytes", "beta-array", "beta-1e39", "seed-2**63", "seed-10**400"],
)
def test_run_kernel_validation_gaps(run_data, name, value):
    mdp, demonstrations = run_data
    with pytest.raises(ValueError, match=f"^{name} must be"):
        run_kernel(_StubKernel(), mdp, demonstrations, **{"seed": 0, "num_samples": 10, name: value})
