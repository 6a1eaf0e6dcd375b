"""``bicrl infer --beta-prior``: the option's parsing and errors, the posterior's ``beta``, and its summary."""

from __future__ import annotations

import numpy as np
import pytest

from bicrl.cli.infer import KERNELS_WITH_LATENT_BETA
from bicrl.io import read_posterior
from bicrl.samplers.registry import KERNELS
from tests.cli.helpers import PAPER_RUN, assert_one_line_error, run, write_problem

STEPS = 200


@pytest.fixture
def problem(tmp_path):
    return write_problem(tmp_path)


def _infer(capsys, problem, *options, out="posterior.nc"):
    path = problem["folder"] / out
    return (*run(capsys, "infer", "--env", problem["env"], "--demos", problem["demos"], "--out", path, *options), path)


@pytest.mark.parametrize(
    "options, fragment",
    [
        (("--beta", "2", "--beta-prior", "LogNormal(0, 1)"), "--beta-prior: not allowed with argument --beta"),
        (("--beta-prior", "Normal(0, 1)"), "--beta-prior: must have positive support"),
        (("--beta-prior", "Uniform(-1, 3)"), "--beta-prior: must have positive support"),
        (("--beta-prior", "Poisson(2)"), "--beta-prior: must be continuous"),
        (("--beta-prior", "LogNormal(0"), "--beta-prior: cannot parse"),
    ],
)
def test_bad_beta_prior_options_are_one_line_usage_errors(capsys, problem, options, fragment):
    status, _, err, out = _infer(capsys, problem, *options)
    assert_one_line_error(status, err, fragment)
    assert not out.exists()


@pytest.mark.parametrize("sampler", [name for name in KERNELS if name not in KERNELS_WITH_LATENT_BETA])
def test_a_sampler_without_beta_moves_refuses_the_option_by_name(capsys, problem, sampler):
    status, _, err, _ = _infer(capsys, problem, "--sampler", sampler, "--beta-prior", "LogNormal(0, 1)")
    assert_one_line_error(
        status,
        err,
        f"--beta-prior: applies to --sampler gibbs or gridwalk or dhmcgibbs or mixedhmc only, not {sampler}",
    )


def test_the_posterior_holds_beta_and_summarize_shows_it(capsys, problem):
    status, _, err, path = _infer(capsys, problem, *PAPER_RUN, "--steps", str(STEPS), "--beta-prior", "LogNormal(0, 1)")
    assert status == 0, err
    tree = read_posterior(path)
    beta = tree["posterior"]["beta"]
    assert beta.dims == ("chain", "draw") and beta.shape == (1, STEPS)
    assert np.all(beta.values > 0)
    assert tree.attrs["beta_prior"] == "LogNormal(0, 1)" and "beta" not in tree.attrs
    assert "beta" in tree["prior"]
    # The pointwise log likelihoods were evaluated at each draw's beta: finite everywhere.
    for values in tree["log_likelihood"].to_dataset().data_vars.values():
        assert np.all(np.isfinite(values.values))
    status, out, err = run(capsys, "summarize", path)
    assert status == 0, err
    assert any(line.split()[:1] == ["beta"] for line in out.splitlines()), out


@pytest.mark.slow
def test_an_interrupted_run_with_a_latent_beta_resumes_to_the_same_draws(problem):
    from tests.cli.test_cli_checkpoint import interrupted_run_resumes_to_the_reference

    options = ("--beta-prior", "LogNormal(0, 1)", "--checkpoint-every", "20")
    interrupted_run_resumes_to_the_reference(
        problem["env"], problem["demos"], problem["folder"], options, sites=("constraints", "penalty", "beta")
    )
