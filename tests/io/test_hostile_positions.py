"""Hostile position files: arbitrary cells, headers and bytes; arguments of the wrong type.

Like every property of the hostile-input suite (:mod:`tests.hostile_helpers`), each one
feeds a reader or constructor arbitrary and adversarial input and checks that the outcome
is a ``ValueError`` naming the field (the file and key or line, or the argument), or a
valid object; anything else (another exception, a warning, a hang) fails it.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bicrl.io.positions import read_position_files
from tests.hostile_helpers import FAST, scratch_folder

# The float32 limits (numbers above 3.4e38, a gamma that rounds to 1) are part of what is tested.
pytestmark = pytest.mark.usefixtures("float32")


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
            (positions,) = read_position_files(str(path), bounds=[[0, 0], [1, 1]])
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
