"""Hostile DEMOS.csv files: arbitrary cells and headers, bytes that are not UTF-8, huge ids.

Like every property of the hostile-input suite (:mod:`tests.hostile_helpers`), each one
feeds a reader or constructor arbitrary and adversarial input and checks that the outcome
is a ``ValueError`` naming the field (the file and key or line, or the argument), or a
valid object; anything else (another exception, a warning, a hang) fails it.
"""

from __future__ import annotations

import os
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bicrl.io import read_demonstrations, write_demonstrations
from bicrl.model import make_demonstrations
from tests.hostile_helpers import FAST, FEW, demonstration_csvs, scratch_folder

# The float32 limits (numbers above 3.4e38, a gamma that rounds to 1) are part of what is tested.
pytestmark = pytest.mark.usefixtures("float32")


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
