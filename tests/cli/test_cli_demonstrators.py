"""``bicrl infer`` on DEMOS.csv with a ``demonstrator`` column: one beta per demonstrator, and its errors."""

from __future__ import annotations

import numpy as np
import pytest

from bicrl.io import read_posterior
from bicrl.samplers.registry import KERNELS
from tests.cli.helpers import PAPER_RUN, assert_one_line_error, run, write_problem

STEPS = 200
DEMOS_TEXT = (
    "row,col,action,trajectory,demonstrator\n"
    "2,2,0,0,alice\n1,2,0,0,alice\n0,2,2,0,alice\n0,1,2,0,alice\n"
    "2,2,2,1,bob\n2,1,0,1,bob\n1,1,0,1,bob\n0,1,2,1,bob\n"
)


@pytest.fixture
def problem(tmp_path):
    files = write_problem(tmp_path)
    files["demos"].write_text(DEMOS_TEXT)
    return files


def _infer(capsys, problem, *options):
    path = problem["folder"] / "posterior.nc"
    return (*run(capsys, "infer", "--env", problem["env"], "--demos", problem["demos"], "--out", path, *options), path)


def test_the_posterior_has_a_beta_per_demonstrator_named_from_the_file(capsys, problem):
    status, _, err, path = _infer(capsys, problem, *PAPER_RUN, "--steps", str(STEPS), "--beta-prior", "LogNormal(0, 1)")
    assert status == 0, err
    tree = read_posterior(path)
    beta = tree["posterior"]["beta"]
    assert beta.dims == ("chain", "draw", "demonstrator") and beta.shape == (1, STEPS, 2)
    assert beta.coords["demonstrator"].values.tolist() == ["alice", "bob"]
    assert np.all(beta.values > 0)
    assert tree["prior"]["beta"].dims == ("chain", "draw", "demonstrator")
    assert tree["observed_data"]["demonstrator"].values.tolist() == ["alice"] * 4 + ["bob"] * 4
    for values in tree["log_likelihood"].to_dataset().data_vars.values():
        assert np.all(np.isfinite(values.values))
    status, out, err = run(capsys, "summarize", path)
    assert status == 0, err
    rows = {line.split()[0] for line in out.splitlines() if line.split()}
    assert {"beta[alice]", "beta[bob]"} <= rows, out


def test_a_fixed_beta_is_shared_with_a_note(capsys, problem):
    status, _, err, path = _infer(capsys, problem, *PAPER_RUN, "--steps", "20", "--beta", "2")
    assert status == 0, err
    assert "2 demonstrators share the fixed --beta 2; give --beta-prior for one beta each" in err
    assert "beta" not in read_posterior(path)["posterior"]


@pytest.mark.parametrize(
    "sampler",
    [name for name, spec in KERNELS.items() if spec.latent_rationality and not spec.per_demonstrator_rationality],
)
def test_a_sampler_without_per_demonstrator_moves_is_refused_before_compiling(capsys, problem, sampler):
    status, _, err, path = _infer(capsys, problem, "--sampler", sampler, "--beta-prior", "LogNormal(0, 1)")
    assert_one_line_error(
        status, err, f"{problem['demos']}: demonstrator: one beta per demonstrator (--beta-prior with a demonstrator"
    )
    assert "compiling" not in err and not path.exists()


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("row,col,action,demonstrator\n2,2,0,alice\n1,2,0, \n", "line 3: demonstrator is empty"),
        (
            "row,col,action,trajectory,demonstrator\n2,2,0,0,alice\n1,2,0,0,bob\n",
            "line 3: trajectory 0 belongs to demonstrator 'alice' (line 2), not 'bob'",
        ),
    ],
)
def test_bad_demonstrator_cells_are_one_line_errors(capsys, problem, text, fragment):
    problem["demos"].write_text(text)
    status, _, err, path = _infer(capsys, problem, "--beta-prior", "LogNormal(0, 1)")
    assert_one_line_error(status, err, f"{problem['demos']}: {fragment}")
    assert not path.exists()


@pytest.mark.slow
def test_an_interrupted_run_with_a_beta_per_demonstrator_resumes_to_the_same_draws(problem):
    from tests.cli.test_cli_checkpoint import interrupted_run_resumes_to_the_reference

    options = ("--beta-prior", "LogNormal(0, 1)", "--checkpoint-every", "20")
    resumed = interrupted_run_resumes_to_the_reference(
        problem["env"], problem["demos"], problem["folder"], options, sites=("constraints", "penalty", "beta")
    )
    assert resumed["posterior"]["beta"].dims == ("chain", "draw", "demonstrator")
