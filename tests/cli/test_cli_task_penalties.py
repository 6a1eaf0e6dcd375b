"""``bicrl infer --task ... --task-penalties hierarchical``: one penalty per task under a hierarchical prior."""

from __future__ import annotations

import signal

import numpy as np
import pytest

from bicrl import cli
from bicrl.io import read_posterior
from tests.cli.helpers import assert_one_line_error, run, run_in_a_fresh_process
from tests.cli.test_cli_checkpoint import _run_until_checkpoint
from tests.cli.test_cli_tasks import _task_options, tasks  # noqa: F401  # the fixture

QUICK = ("--chains", "2", "--warmup", "10", "--steps", "20")


# Slow: compiling gibbs on the union takes about 30 s on 2 cores.
@pytest.mark.slow
def test_hierarchical_penalties_have_a_task_dim_and_are_judged(capsys, tasks):  # noqa: F811
    options = (*_task_options(tasks), "--task-penalties", "hierarchical", "--out", tasks["out"], *QUICK)
    status, out, err = run(capsys, "infer", *options)
    assert status == 0, err
    tree = read_posterior(tasks["out"])
    penalty = tree["posterior"]["penalty"]
    assert penalty.dims == ("chain", "draw", "task") and penalty.shape == (2, 20, 2)
    # The ENV files' stems name the tasks.
    assert penalty.coords["task"].values.tolist() == ["env", "other"]
    for site in ("penalty_location", "penalty_spread"):
        assert tree["posterior"][site].dims == ("chain", "draw")
    assert tree["map_estimate"]["penalty"].dims == ("chain", "task")
    assert tree.attrs["task_penalties"] == "hierarchical"
    assert tree.attrs["penalty_spread_prior"] == "HalfNormal(10)"
    assert "Verdict:" in out

    status, out, err = run(capsys, "summarize", tasks["out"], "--env", tasks["env"])
    assert status == 0, err
    assert "penalty[env]" in out and "penalty[other]" in out and "penalty_location" in out
    assert "MAP (penalty " in out
    # Planning from per-task penalties is not implemented: refused in one line.
    plan = ("--posterior", tasks["out"], "--env", tasks["env"], "--out", tasks["folder"] / "plan.json")
    status, _, err = run(capsys, "plan", *plan)
    assert_one_line_error(status, err, "posterior/penalty: per-task penalties are not implemented for bicrl plan")


@pytest.mark.parametrize(
    ("make_bad", "fragment"),
    [
        (
            lambda files: ("--env", files["env"], "--demos", files["demos"], "--task-penalties", "hierarchical"),
            "--task-penalties: needs two or more --task ENV.json:DEMOS.csv, got no --task",
        ),
        (
            lambda files: ("--task", f"{files['env']}:{files['demos']}", "--task-penalties", "hierarchical"),
            "--task-penalties: needs two or more --task ENV.json:DEMOS.csv, got one --task",
        ),
        (
            lambda files: (*_task_options(files), "--task-penalties", "hierarchical", "--sampler", "gridwalk"),
            "--task-penalties hierarchical: gridwalk does not sample per-task penalties; use --sampler gibbs",
        ),
        (
            lambda files: (*_task_options(files), "--penalty-spread-prior", "HalfNormal(2)"),
            "--penalty-spread-prior: needs --task-penalties hierarchical",
        ),
        (
            lambda files: (
                *_task_options(files),
                "--task-penalties",
                "hierarchical",
                "--penalty-spread-prior",
                "Normal(0, 1)",
            ),
            "--penalty-spread-prior: must have positive support",
        ),
        (lambda files: (*_task_options(files), "--task-penalties", "each"), "invalid choice: 'each'"),
    ],
)
def test_bad_task_penalty_options_are_refused_in_one_line(capsys, tasks, make_bad, fragment):  # noqa: F811
    status, _, err = run(capsys, "infer", *make_bad(tasks), "--out", tasks["out"])
    assert_one_line_error(status, err, fragment)
    assert not tasks["out"].exists()


def test_a_kernel_without_task_penalties_is_refused_before_jax(tasks):  # noqa: F811
    imported_jax, status, err = run_in_a_fresh_process(
        "infer", *_task_options(tasks), "--task-penalties", "hierarchical", "--sampler", "gridwalk",
        "--out", tasks["out"],
    )  # fmt: skip
    assert (imported_jax, status) == (False, 2), err


@pytest.mark.slow
def test_an_interrupted_run_with_task_penalties_resumes_to_the_same_draws(tasks):  # noqa: F811
    argv = [
        "infer",
        *map(str, _task_options(tasks)),
        "--task-penalties",
        "hierarchical",
        "--chains",
        "2",
        "--warmup",
        "10",
        "--steps",
        "60",
        "--seed",
        "4",
    ]
    reference = tasks["folder"] / "reference.nc"
    assert cli.main([*argv, "--out", str(reference)]) == 0
    resumed = [*argv, "--out", str(tasks["out"]), "--checkpoint-every", "20"]
    status, err = _run_until_checkpoint(resumed, 2, signal.SIGINT)
    assert status != 0 and "interrupted" in err, err
    assert cli.main([*resumed, "--resume"]) == 0
    ours, theirs = read_posterior(tasks["out"]), read_posterior(reference)
    for name in ("constraints", "penalty", "penalty_location", "penalty_spread"):
        np.testing.assert_array_equal(ours["posterior"][name].values, theirs["posterior"][name].values, err_msg=name)
