"""``bicrl infer --beta-scale-prior``: a shared rationality scale over the demonstrators, and its errors."""

from __future__ import annotations

import numpy as np
import pytest

from bicrl.io import read_posterior
from tests.cli.helpers import PAPER_RUN, assert_one_line_error, run
from tests.cli.test_cli_demonstrators import _infer, problem  # noqa: F401  # the fixture

STEPS = 200
HIERARCHY = ("--beta-prior", "LogNormal(0, 0.5)", "--beta-scale-prior", "LogNormal(0, 1)")


def test_the_posterior_has_a_shared_scale_beside_each_demonstrators_beta(capsys, problem):  # noqa: F811
    status, _, err, path = _infer(capsys, problem, *PAPER_RUN, "--steps", str(STEPS), *HIERARCHY)
    assert status == 0, err
    tree = read_posterior(path)
    scale = tree["posterior"]["beta_scale"]
    assert scale.dims == ("chain", "draw") and scale.shape == (1, STEPS)
    assert np.all(scale.values > 0) and np.unique(scale.values).size > 1
    assert tree["posterior"]["beta"].dims == ("chain", "draw", "demonstrator")
    assert tree["prior"]["beta_scale"].dims == ("chain", "draw")
    assert tree.attrs["beta_scale_prior"] == "LogNormal(0, 1)"
    status, out, err = run(capsys, "summarize", path)
    assert status == 0, err
    rows = {line.split()[0] for line in out.splitlines() if line.split()}
    assert {"beta_scale", "beta[alice]", "beta[bob]"} <= rows, out


@pytest.mark.parametrize(
    "options, fragment",
    [
        (("--beta-scale-prior", "LogNormal(0, 1)"), "--beta-scale-prior: needs --beta-prior"),
        (
            ("--beta-prior", "LogNormal(0, 1)", "--beta-scale-prior", "Normal(0, 1)"),
            "--beta-scale-prior: must have positive support",
        ),
        (("--sampler", "informed", *HIERARCHY), "--beta-prior: applies to --sampler"),
        (("--sampler", "dhmcgibbs", *HIERARCHY), "demonstrator: one beta per demonstrator"),
    ],
)
def test_bad_scale_options_are_one_line_errors_before_compiling(capsys, problem, options, fragment):  # noqa: F811
    status, _, err, path = _infer(capsys, problem, *options)
    assert_one_line_error(status, err, fragment)
    assert "compiling" not in err and not path.exists()


@pytest.mark.parametrize(
    "text, found",
    [
        ("row,col,action,trajectory\n2,2,0,0\n1,2,0,0\n", "there is no demonstrator column"),
        ("row,col,action,trajectory,demonstrator\n2,2,0,0,alice\n1,2,0,0,alice\n", "it names only 'alice'"),
    ],
)
def test_a_scale_needs_two_demonstrators_in_the_file(capsys, problem, text, found):  # noqa: F811
    problem["demos"].write_text(text)
    status, _, err, path = _infer(capsys, problem, *HIERARCHY)
    assert_one_line_error(
        status, err, f"{problem['demos']}: demonstrator: --beta-scale-prior shares a scale among two or more"
    )
    assert found in err and not path.exists()
