"""ENV.json ``"type": "gymnasium"``: reading, and refusing bad files in one line naming the file and the key."""

from __future__ import annotations

import json
import sys

import gymnasium
import numpy as np
import pytest

from bicrl.envs.cliff_walking import cliff_walking_environment
from bicrl.io import read_environment, write_environment_spec

CLIFF_SPEC = {"type": "gymnasium", "id": "CliffWalking-v1", "kwargs": {"is_slippery": False}, "gamma": 0.9}


def _write(folder, spec):
    path = folder / "env.json"
    path.write_text(json.dumps(spec))
    return path


def test_cliff_walking_reads_as_the_nominal_mdp_with_the_cliff_as_truth(tmp_path):
    environment = read_environment(_write(tmp_path, CLIFF_SPEC))
    expected = cliff_walking_environment(gymnasium.make("CliffWalking-v1"), gamma=0.9)
    for field in expected.mdp._fields:
        np.testing.assert_array_equal(
            np.asarray(getattr(environment.mdp, field)), np.asarray(getattr(expected.mdp, field))
        )
    np.testing.assert_array_equal(environment.true_constraints, expected.true_constraints)
    assert environment.true_penalty == -100.0
    np.testing.assert_array_equal(environment.start_states, [36])


def test_other_ids_carry_no_truth_and_default_gamma(tmp_path):
    environment = read_environment(_write(tmp_path, {"type": "gymnasium", "id": "FrozenLake8x8-v1"}))
    assert environment.mdp.n_states == 64 and float(environment.mdp.gamma) == pytest.approx(0.95)
    assert environment.true_constraints is None and environment.true_penalty is None
    taxi = {"type": "gymnasium", "id": "Taxi-v4", "rewards": [-1.0] * 500}
    assert read_environment(_write(tmp_path, taxi)).mdp.n_actions == 6


def test_a_valid_spec_is_written_and_read_back(tmp_path):
    path = write_environment_spec(tmp_path / "written.json", CLIFF_SPEC)
    assert json.loads(path.read_text()) == CLIFF_SPEC


@pytest.mark.parametrize(
    ("change", "key", "fragment"),
    [
        ({"id": "CartPole-v1"}, "id", "is not one of Gymnasium's toy-text environments"),
        ({"id": "Blackjack-v1", "kwargs": {}}, "id", "has no transition table"),
        ({"id": ["CliffWalking-v1"]}, "id", "must be a string"),
        ({"id": "Taxi-v4", "kwargs": {}}, "id", "Taxi-v4: env.unwrapped.P: state 1 is entered with reward"),
        ({"kwargs": {"is_slippery": "yes"}}, "kwargs", "is_slippery: must be true or false"),
        ({"kwargs": {"render_mode": "human"}}, "kwargs", "render_mode: refused"),
        ({"kwargs": {"shape": [4, 12]}}, "kwargs", "'shape': not a parameter of CliffWalking-v1"),
        ({"kwargs": [1]}, "kwargs", "must be an object"),
        ({"gamma": 1.0}, "gamma", "must lie in (0, 1)"),
        ({"gamma": 0.99999999}, "gamma", "rounds to 1"),
        ({"rewards": [-1.0] * 48}, "rewards", "not allowed for CliffWalking"),
        ({"id": "Taxi-v4", "kwargs": {}, "rewards": [-1.0] * 3}, "rewards", "must have 500 entries"),
        ({"id": "Taxi-v4", "kwargs": {}, "rewards": [1e300] * 500}, "rewards", "too large for float32"),
        ({"id": "Taxi-v4", "kwargs": {}, "rewards": ["a"] * 500}, "rewards", "must be a list of numbers"),
        ({"seed": 1}, "seed", "unknown key for type 'gymnasium'"),
    ],
)
def test_a_bad_spec_is_one_line_naming_the_file_and_key(tmp_path, change, key, fragment):
    path = _write(tmp_path, {**CLIFF_SPEC, **change})
    with pytest.raises(ValueError) as info:
        read_environment(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}: ") and fragment in message and "\n" not in message, message


def test_without_gymnasium_the_type_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnasium", None)  # makes `import gymnasium` raise ImportError
    path = _write(tmp_path, CLIFF_SPEC)
    with pytest.raises(ValueError) as info:
        read_environment(path)
    assert str(info.value) == f"{path}: type: 'gymnasium' needs the gymnasium package: pip install 'bicrl[gymnasium]'"
