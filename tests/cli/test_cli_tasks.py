"""``bicrl infer --task ENV.json:DEMOS.csv ...``: several tasks sharing their bits and the penalty."""

from __future__ import annotations

import json

import pytest

from bicrl.io import read_posterior
from tests.cli.helpers import ENV_SPEC, PAPER_RUN, assert_one_line_error, run, run_in_a_fresh_process, write_problem

STEPS = 100
# The same 3 x 3 grid with the goal in the opposite corner, and two pairs walking towards it.
OTHER_GOAL = {**ENV_SPEC, "goal": [[2, 2]], "start": [[0, 0]]}
OTHER_DEMOS = "row,col,action\n0,0,1\n1,0,3\n"


@pytest.fixture
def tasks(tmp_path):
    files = write_problem(tmp_path)
    files["other_env"] = tmp_path / "other.json"
    files["other_env"].write_text(json.dumps(OTHER_GOAL))
    files["other_demos"] = tmp_path / "other.csv"
    files["other_demos"].write_text(OTHER_DEMOS)
    files["out"] = tmp_path / "posterior.nc"
    return files


def _task_options(files):
    return (
        "--task",
        f"{files['env']}:{files['demos']}",
        "--task",
        f"{files['other_env']}:{files['other_demos']}",
    )


def test_two_tasks_give_one_posterior_over_the_grid(capsys, tasks):
    status, out, err = run(capsys, "infer", *_task_options(tasks), "--out", tasks["out"], *PAPER_RUN, "--steps", STEPS)
    assert status == 0, err
    assert f"Wrote {tasks['out']}: gridwalk, 1 chain x {STEPS} draws from 6 pairs" in out
    tree = read_posterior(tasks["out"])
    constraints = tree["posterior"]["constraints"]
    assert constraints.dims == ("chain", "draw", "row", "col") and constraints.shape == (1, STEPS, 3, 3)
    assert tree.attrs["tasks"] == " ".join(_task_options(tasks)[1::2])
    assert tree.attrs["convergence"] in ("converged", "not converged")

    status, out, err = run(capsys, "summarize", tasks["out"], "--env", tasks["env"])
    assert status == 0, err


# A gibbs compilation (about 20 s): in the slow run, which CI runs too, beside the exact test of several tasks.
@pytest.mark.slow
def test_the_default_sampler_runs_several_tasks(capsys, tasks):
    options = ("--chains", "1", "--warmup", "10", "--steps", "20")
    status, _, err = run(capsys, "infer", *_task_options(tasks), "--out", tasks["out"], *options)
    assert status == 0, err
    assert read_posterior(tasks["out"])["posterior"]["constraints"].shape == (1, 20, 3, 3)


@pytest.mark.parametrize(
    ("make_bad", "fragment"),
    [
        (lambda files: ("--task", f"{files['env']}"), "task: must be ENV.json:DEMOS.csv"),
        (lambda files: ("--task", f"{files['env']}:"), "task: must be ENV.json:DEMOS.csv"),
        (lambda files: ("--task", f"{files['env']}:{files['folder']}/missing.csv"), "missing.csv"),
        (lambda files: ("--env", files["env"], *_task_options(files)), "--task: not with --env"),
        (lambda files: ("--demos", files["demos"], *_task_options(files)), "not allowed with argument"),
        (lambda files: ("--demos", files["demos"]), "--env: required with --demos"),
        (
            lambda files: (*_task_options(files), "--sampler", "dhmcgibbs"),
            "--sampler: dhmcgibbs does not sample several tasks",
        ),
    ],
)
def test_bad_task_options_are_refused_in_one_line(capsys, tasks, make_bad, fragment):
    status, _, err = run(capsys, "infer", *make_bad(tasks), "--out", tasks["out"])
    assert_one_line_error(status, err, fragment)
    assert not tasks["out"].exists()


def test_tasks_of_different_grids_are_refused_naming_the_file_before_jax(tasks):
    tasks["other_env"].write_text(json.dumps({**OTHER_GOAL, "rows": 4}))
    imported_jax, status, err = run_in_a_fresh_process("infer", *_task_options(tasks), "--out", tasks["out"])
    assert (imported_jax, status) == (False, 2), err
    (line,) = err.splitlines()
    assert line.startswith(f"bicrl: error: {tasks['other_env']}: rows, cols: a 4 x 3 grid, but {tasks['env']} is 3 x 3")


def test_tasks_whose_state_counts_differ_are_refused_naming_the_file(capsys, tasks):
    # A 2-state MDP with the grid's 4 actions: the sizes differ only once it is built.
    transitions = [[[1.0, 0.0]] * 4, [[0.0, 1.0]] * 4]
    tabular = {"type": "tabular", "transitions": transitions, "rewards": [0.0, -1.0], "terminal": [0], "start": [1]}
    tasks["other_env"].write_text(json.dumps({**tabular, "gamma": 0.95}))
    tasks["other_demos"].write_text("state,action\n1,0\n")
    status, _, err = run(capsys, "infer", *_task_options(tasks), "--out", tasks["out"], *PAPER_RUN)
    assert_one_line_error(status, err, f"{tasks['other_env']}: n_states is 2, but {tasks['env']} has 9")


def test_a_demonstrator_column_is_refused_naming_the_file(capsys, tasks):
    tasks["other_demos"].write_text("row,col,action,demonstrator\n0,0,1,ann\n")
    status, _, err = run(capsys, "infer", *_task_options(tasks), "--out", tasks["out"], *PAPER_RUN)
    assert_one_line_error(status, err, f"{tasks['other_demos']}: demonstrator: ")


def _feature_tasks(tasks, other_names=None):
    """The 3 x 3 grid and a 2 x 2 layout, both with lava, grass and mud (test_cli_features.py's)."""
    from tests.cli.test_cli_features import FEATURE_SPEC, OTHER_SPEC

    tasks["env"].write_text(json.dumps(FEATURE_SPEC))
    other = {**OTHER_SPEC, "constraint_on": "feature"}
    if other_names is not None:
        other["feature_names"] = other_names
    tasks["other_env"].write_text(json.dumps(other))
    tasks["other_demos"].write_text("row,col,action\n1,0,0\n")
    return tasks


def test_tasks_of_different_layouts_share_feature_bits(capsys, tasks):
    _feature_tasks(tasks)
    status, out, err = run(capsys, "infer", *_task_options(tasks), "--out", tasks["out"], *PAPER_RUN, "--steps", STEPS)
    assert status == 0, err
    constraints = read_posterior(tasks["out"])["posterior"]["constraints"]
    assert constraints.dims == ("chain", "draw", "feature")
    assert constraints.coords["feature"].values.tolist() == ["lava", "grass", "mud"]
    assert "from 5 pairs" in out


def test_tasks_whose_feature_names_differ_are_refused_naming_the_file(capsys, tasks):
    _feature_tasks(tasks, other_names=["lava", "mud", "grass"])
    status, _, err = run(capsys, "infer", *_task_options(tasks), "--out", tasks["out"], *PAPER_RUN)
    assert_one_line_error(status, err, f"{tasks['other_env']}: features: names")


def test_a_mix_of_feature_and_state_bits_is_refused_naming_the_file(capsys, tasks):
    from tests.cli.test_cli_features import FEATURE_SPEC

    tasks["env"].write_text(json.dumps(FEATURE_SPEC))
    status, _, err = run(capsys, "infer", *_task_options(tasks), "--out", tasks["out"], *PAPER_RUN)
    assert_one_line_error(status, err, f"{tasks['other_env']}: constraint_on: tasks share bits either by feature")
