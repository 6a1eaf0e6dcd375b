"""A person as the expert: answers read from a CSV file, and ``ask=True`` waiting for the file to grow."""

import jax
import numpy as np
import pytest

from bicrl.active.answer_file import answer_file_expert
from bicrl.model import gridworld

KEY = jax.random.key(0)  # an expert takes a key; a person's answers do not use it


def _environment():
    return gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9)


class FakeTime:
    """A clock and a sleep that advance it, running ``actions[k]`` (if any) at the k-th sleep."""

    def __init__(self, actions=None):
        self.now = 0.0
        self.sleeps = 0
        self.actions = actions or {}

    def clock(self):
        return self.now

    def sleep(self, seconds):
        self.now += seconds
        self.sleeps += 1
        if self.sleeps in self.actions:
            self.actions[self.sleeps]()


def _asking_expert(path, fake, messages, timeout=5.0):
    return answer_file_expert(
        path,
        _environment(),
        ask=True,
        timeout=timeout,
        poll_interval=0.5,
        announce=messages.append,
        clock=fake.clock,
        sleep=fake.sleep,
    )


def test_answers_are_taken_by_state_in_file_order_and_the_file_is_never_written(tmp_path):
    path = tmp_path / "answers.csv"
    # State 5 is (1, 2), state 7 is (2, 1); the trajectory column is read and ignored.
    path.write_text("row,col,action,trajectory\n1,2,3,0\n2,1,0,0\n1,2,1,4\n1,2,2,4\n")
    before = path.read_bytes(), path.stat().st_mtime_ns
    expert = answer_file_expert(path, _environment())
    np.testing.assert_array_equal(expert(5, 2, KEY), [3, 1])
    np.testing.assert_array_equal(expert(7, 1, KEY), [0])
    np.testing.assert_array_equal(expert(5, 1, KEY), [2])  # the next unused answer at state 5
    with pytest.raises(ValueError, match=r"answers.csv: row 1, col 2 \(state 5\): 0 unused answer\(s\), 1 needed"):
        expert(5, 1, KEY)
    assert (path.read_bytes(), path.stat().st_mtime_ns) == before


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (None, "answers.csv: cannot read"),
        ("row,col,action\n1,2\n", "answers.csv: line 2: expected 3 cells"),
        ("row,col,action\n1,5,0\n", "answers.csv: line 2: col 5 out of range"),
        ("row,col,action\n1,2,4\n", "answers.csv: line 2: action 4 out of range"),
        ("row,col,action\n1,2,1e9\n", "answers.csv: line 2: action must be an integer"),
        ("row,col,action\n", "answers.csv: line 2: no state-action pairs"),
    ],
)
def test_a_file_that_is_not_valid_answers_is_a_one_line_error_naming_it(tmp_path, text, message):
    path = tmp_path / "answers.csv"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ValueError, match=message) as error:
        answer_file_expert(path, _environment())(5, 1, KEY)
    assert "\n" not in str(error.value)


def test_ask_announces_the_state_and_waits_for_the_file_to_appear(tmp_path):
    path = tmp_path / "answers.csv"
    messages = []
    fake = FakeTime({3: lambda: path.write_text("row,col,action\n1,2,3\n1,2,0\n")})
    expert = _asking_expert(path, fake, messages)
    np.testing.assert_array_equal(expert(5, 2, KEY), [3, 0])
    (message,) = messages
    assert "Query 1: demonstrate 2 more action(s) at row 1, col 2 (state 5)" in message
    assert "'1,2,ACTION'" in message and str(path) in message and "waiting up to 5 s" in message
    # Written at the 3rd look, read once it held still for one interval: at the 4th.
    assert fake.sleeps == 4


def test_ask_reads_a_growing_file_only_once_it_holds_still(tmp_path):
    """A line half written when the file is looked at must not be read (it would be an error)."""
    path = tmp_path / "answers.csv"
    path.write_text("row,col,action\n")  # a header alone: no answers yet
    messages = []

    def append(text):
        with open(path, "a") as handle:
            handle.write(text)

    fake = FakeTime({1: lambda: append("1,2"), 2: lambda: append(",1\n2,1,0\n")})
    expert = _asking_expert(path, fake, messages)
    np.testing.assert_array_equal(expert(5, 1, KEY), [1])
    assert len(messages) == 1 and fake.sleeps == 3
    np.testing.assert_array_equal(expert(7, 1, KEY), [0])  # already in the pool: no request
    assert len(messages) == 1


def test_ask_times_out_with_a_message_that_says_how_to_resume(tmp_path):
    path = tmp_path / "answers.csv"
    path.write_text("row,col,action\n1,2,3\n")
    messages = []
    fake = FakeTime()
    expert = _asking_expert(path, fake, messages, timeout=2.0)
    with pytest.raises(ValueError, match=r"answers.csv: no 2 answers at row 1, col 2 \(state 5\) after 2 s") as error:
        expert(5, 2, KEY)
    assert "--ask-timeout" in str(error.value) and "run the same command again to resume" in str(error.value)
    assert "demonstrate 1 more action(s)" in messages[0]
    assert fake.now == pytest.approx(2.0)


def test_answers_read_before_must_stay_the_first_pairs_of_the_file(tmp_path):
    path = tmp_path / "answers.csv"
    path.write_text("row,col,action\n1,2,3\n")
    fake = FakeTime({2: lambda: path.write_text("row,col,action\n1,2,0\n1,2,1\n")})  # edited, not appended
    expert = _asking_expert(path, fake, [])
    np.testing.assert_array_equal(expert(5, 1, KEY), [3])
    with pytest.raises(ValueError, match="answers.csv: its first 1 pairs changed since they were read"):
        expert(5, 1, KEY)


@pytest.mark.parametrize(("name", "value"), [("timeout", 0.0), ("timeout", float("nan")), ("poll_interval", -1.0)])
def test_bad_waits_are_refused(tmp_path, name, value):
    with pytest.raises(ValueError, match=f"{name} must be a finite number of seconds > 0"):
        answer_file_expert(tmp_path / "answers.csv", _environment(), **{name: value})
