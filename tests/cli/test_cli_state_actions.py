"""``bicrl simulate``, ``infer`` and ``summarize`` with state-action constraints (``constraint_on: "state_action"``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bicrl.cli import report
from bicrl.io import read_posterior
from bicrl.model.state_actions import ACTION_DIM
from bicrl.samplers.registry import KERNELS
from tests.cli.helpers import ENV_SPEC, PAPER_RUN, assert_one_line_error, run, write_problem

STEPS = 200
# The 3 x 3 grid of ENV_SPEC: the expert must not go up from the start (2, 2), nor left from (1, 2).
STATE_ACTION_SPEC = {
    **ENV_SPEC,
    "constraint_on": "state_action",
    "true_constraints": [[2, 2, "up"], [1, 2, "left"]],
}


def test_the_report_names_the_action_dim_as_the_model_does():
    assert report.ACTION_DIM == ACTION_DIM


@pytest.fixture
def problem(tmp_path):
    files = write_problem(tmp_path)
    files["env"].write_text(json.dumps(STATE_ACTION_SPEC))
    return files


def _infer(capsys, problem, *options):
    path = problem["folder"] / "posterior.nc"
    return (*run(capsys, "infer", "--env", problem["env"], "--demos", problem["demos"], "--out", path, *options), path)


def test_simulate_infer_and_summarize(capsys, problem):
    demos = problem["folder"] / "simulated.csv"
    status, _, err = run(
        capsys, "simulate", "--env", problem["env"], "--trajectories", 5, "--beta", 2, "--seed", 0, "--out", demos
    )
    assert status == 0, err
    rows = [row.split(",") for row in demos.read_text().splitlines()[1:]]
    # The expert's first step from the start: up (action 0) pays the penalty, so it goes left (2) or down (1).
    assert rows and all(action != "0" for row, col, action, *_ in rows if (row, col) == ("2", "2"))
    problem["demos"] = demos

    status, _, err, path = _infer(capsys, problem, *PAPER_RUN, "--steps", str(STEPS))
    assert status == 0, err
    tree = read_posterior(path)
    constraints = tree["posterior"]["constraints"]
    assert constraints.dims == ("chain", "draw", "row", "col", "action") and constraints.shape == (1, STEPS, 3, 3, 4)
    assert constraints.coords["action"].values.tolist() == ["up", "down", "left", "right"]
    assert tree.attrs["constraint_on"] == "state_action"
    assert set(np.unique(constraints.values)) <= {0, 1}

    status, out, err = run(capsys, "summarize", path, "--env", problem["env"])
    assert status == 0, err
    assert "Posterior mean P(constraint | D) per action (3 x 3):" in out
    assert " up:" in out and " right:" in out
    assert "Metrics against 2 true constrained (state, action) pairs" in out

    # Commands not implemented for state-action constraints say so, naming the file and field.
    status, _, err = run(capsys, "plot", path, "--out", problem["folder"] / "figures")
    assert_one_line_error(status, err, f"{path}: posterior/constraints: state-action constraints are not implemented")
    status, _, err = run(capsys, "plan", "--posterior", path, "--out", problem["folder"] / "policy.json")
    assert_one_line_error(status, err, f"{path}: posterior/constraints: state-action constraints are not implemented")
    status, _, err = run(capsys, "compare", "--env", problem["env"], "--demos", problem["demos"])
    assert_one_line_error(status, err, f'{problem["env"]}: constraint_on: "state_action" is not implemented for bicrl')
    # A state-constraint environment does not judge a state-action posterior.
    state_env = problem["folder"] / "state.json"
    state_env.write_text(json.dumps(ENV_SPEC))
    status, _, err = run(capsys, "summarize", path, "--env", state_env)
    assert_one_line_error(status, err, f"{state_env}: constraint_on: state does not match {path}")


@pytest.mark.parametrize("sampler", [name for name, spec in KERNELS.items() if not spec.state_action_constraints])
def test_a_sampler_without_state_action_constraints_is_refused_before_compiling(capsys, problem, sampler):
    status, _, err, path = _infer(capsys, problem, "--sampler", sampler)
    assert_one_line_error(
        status, err, f"--sampler: {sampler} does not sample state-action constraints ({problem['env']}"
    )
    assert "compiling" not in err and not path.exists()


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (
            {"true_constraints": [[2, 2]]},
            'true_constraints: with constraint_on state_action, must list [row, col, "action"]',
        ),
        ({"true_constraints": [[2, 2, "north"]]}, "true_constraints: unknown action 'north'"),
        ({"true_constraints": [[3, 2, "up"]]}, "true_constraints: cell [3, 2] is off the 3 x 3 grid"),
        ({"features": [[1]] * 9}, 'constraint_on: "state_action" with a "features" matrix is not implemented'),
    ],
)
def test_bad_state_action_keys_are_one_line_errors_naming_the_file_and_field(capsys, problem, change, fragment):
    problem["env"].write_text(json.dumps({**STATE_ACTION_SPEC, **change}))
    status, _, err, path = _infer(capsys, problem, *PAPER_RUN)
    assert_one_line_error(status, err, f"{problem['env']}: {fragment}")
    assert "compiling" not in err and not path.exists()


# Three states, two actions: from 0, action 0 goes to 1 and action 1 to 2; 1 and 2 lead to 2, the terminal goal.
TABULAR_SPEC = {
    "type": "tabular",
    "transitions": [[[0, 1, 0], [0, 0, 1]], [[0, 0, 1], [0, 0, 1]], [[0, 0, 1], [0, 0, 1]]],
    "rewards": [-1.0, -1.0, 2.0],
    "terminal": [2],
    "start": [0],
    "gamma": 0.9,
    "constraint_on": "state_action",
    "true_constraints": [[0, 1]],
    "true_penalty": -5.0,
}


def test_a_tabular_environment_has_dims_state_and_action(capsys, tmp_path):
    env = tmp_path / "tabular.json"
    env.write_text(json.dumps(TABULAR_SPEC))
    demos = tmp_path / "demos.csv"
    demos.write_text("state,action\n0,0\n1,0\n0,0\n1,1\n")
    path = tmp_path / "posterior.nc"
    status, _, err = run(capsys, "infer", "--env", env, "--demos", demos, "--out", path, *PAPER_RUN, "--steps", 50)
    assert status == 0, err
    constraints = read_posterior(path)["posterior"]["constraints"]
    assert constraints.dims == ("chain", "draw", "state", "action") and constraints.shape == (1, 50, 3, 2)
    assert constraints.coords["action"].values.tolist() == ["0", "1"]
    status, out, err = run(capsys, "summarize", path, "--env", env)
    assert status == 0, err
    assert " 0:\n  state 0:" in out and "Metrics against 1 true constrained (state, action) pairs" in out


@pytest.mark.slow
def test_an_interrupted_run_with_state_action_constraints_resumes_to_the_same_draws(problem):
    from tests.cli.test_cli_checkpoint import interrupted_run_resumes_to_the_reference

    resumed = interrupted_run_resumes_to_the_reference(
        problem["env"], problem["demos"], problem["folder"], ("--checkpoint-every", "20")
    )
    assert resumed["posterior"]["constraints"].dims == ("chain", "draw", "row", "col", "action")
