"""DEMOS.csv's optional ``demonstrator`` column: read, written back, and its errors (file and line)."""

import numpy as np
import pytest

from bicrl.io import demonstrations_text, read_demonstrations
from bicrl.model import gridworld


@pytest.fixture
def environment():
    return gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)])


def _read(tmp_path, environment, text):
    path = tmp_path / "demos.csv"
    path.write_text(text)
    return read_demonstrations(path, environment), path


def test_the_names_in_order_of_first_appearance(tmp_path, environment):
    text = "row,col,action,trajectory,demonstrator\n2,2,0,0,bob\n1,2,0,0,bob\n2,2,3,1, alice\n2,1,0,2,bob\n"
    demonstrations, _ = _read(tmp_path, environment, text)
    assert demonstrations.demonstrator_names == ("bob", "alice")  # blanks around a cell are not part of it
    assert demonstrations.demonstrator.tolist() == [0, 0, 1, 0]
    assert demonstrations.trajectory.tolist() == [0, 0, 1, 2]


def test_written_back_as_read(tmp_path, environment):
    text = 'demonstrator,row,col,action\n"Smith, J.",2,2,0\nlee,1,2,0\n"Smith, J.",0,2,2\n'
    demonstrations, _ = _read(tmp_path, environment, text)
    # Without a trajectory column each demonstrator's pairs are one trajectory.
    assert demonstrations.trajectory.tolist() == [0, 1, 0]
    again, _ = _read(tmp_path, environment, demonstrations_text(demonstrations, environment))
    assert again.demonstrator_names == ("Smith, J.", "lee")
    for field in ("state", "action", "trajectory", "demonstrator"):
        np.testing.assert_array_equal(getattr(again, field), getattr(demonstrations, field))


def test_without_the_column_nothing_changes(tmp_path, environment):
    demonstrations, _ = _read(tmp_path, environment, "row,col,action\n2,2,0\n")
    assert demonstrations.demonstrator is None and demonstrations.demonstrator_names is None
    assert "demonstrator" not in demonstrations_text(demonstrations, environment)


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "row,col,action,demonstrator\n2,2,0,alice\n1,2,0,\n",
            "line 3: demonstrator is empty (with a demonstrator column every row needs a name)",
        ),
        ("row,col,action,demonstrator\n2,2,0,alice\n1,2,0\n", "line 3: expected 4 cells"),
        (
            "row,col,action,trajectory,demonstrator\n2,2,0,0,alice\n1,2,0,0,alice\n2,2,3,0,bob\n",
            "line 4: trajectory 0 belongs to demonstrator 'alice' (line 2), not 'bob'",
        ),
        ("row,col,action,demonstrator,demonstrator\n2,2,0,a,a\n", "line 1: column 'demonstrator' appears twice"),
    ],
)
def test_bad_demonstrator_cells_are_one_line_errors_naming_file_and_line(tmp_path, environment, text, message):
    path = tmp_path / "demos.csv"
    path.write_text(text)
    with pytest.raises(ValueError) as error:
        read_demonstrations(path, environment)
    assert str(error.value).startswith(f"{path}: ") and message in str(error.value)
    assert "\n" not in str(error.value)
