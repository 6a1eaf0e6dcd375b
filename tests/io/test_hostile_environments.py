"""Hostile ENV.json files: mutated specs, garbage bytes, pathological JSON, huge numbers.

Like every property of the hostile-input suite (:mod:`tests.hostile_helpers`), each one
feeds a reader or constructor arbitrary and adversarial input and checks that the outcome
is a ``ValueError`` naming the field (the file and key or line, or the argument), or a
valid object; anything else (another exception, a warning, a hang) fails it.
"""

from __future__ import annotations

import json
import os
import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bicrl.io import ENVIRONMENT_FORMATS, read_environment, write_environment_spec
from tests.hostile_helpers import (
    BASE_SPECS,
    FAST,
    FEW,
    FORMATS,
    NAN,
    TABULAR_SPEC,
    assert_valid_environment,
    mutated_specs,
    named_key,
    scratch_folder,
    transition_tensors,
)

# The float32 limits (numbers above 3.4e38, a gamma that rounds to 1) are part of what is tested.
pytestmark = pytest.mark.usefixtures("float32")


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
            if action == "add":  # an unknown key is always the one reported (it may hold ':' or ' ', as in {":": 1})
                assert str(error).startswith(f"{path}: {key}: "), str(error)
            else:
                named = named_key(str(error), str(path))
                allowed = {"type", *form.required, *form.optional}
                if isinstance(spec.get("type"), str) and spec["type"] in ENVIRONMENT_FORMATS:
                    allowed |= set(ENVIRONMENT_FORMATS[spec["type"]].optional)
                    allowed |= set(ENVIRONMENT_FORMATS[spec["type"]].required)
                assert named in allowed, str(error)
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
    ("pointmass", {"goal_reward": 4.3e36}, "goal_reward"),  # finite, but V overflows float32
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
