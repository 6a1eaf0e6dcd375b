"""The command line on a Gymnasium environment: simulate, infer, then summarize and plot with no ``--env``."""

from __future__ import annotations

import json

import pytest

from bicrl.cli.plot import OUTPUT_FILES
from bicrl.io import read_posterior
from tests.cli.helpers import PAPER_RUN, assert_one_line_error, run

CLIFF_SPEC = {"type": "gymnasium", "id": "CliffWalking-v1", "kwargs": {"is_slippery": False}}


@pytest.fixture(scope="module")
def cliff_posterior(tmp_path_factory):
    """A short Grid-Walk run on 8 simulated CliffWalking trajectories, once for the module: (folder, posterior)."""
    from bicrl import cli

    folder = tmp_path_factory.mktemp("cliff")
    env = folder / "env.json"
    env.write_text(json.dumps(CLIFF_SPEC))
    demos, out = folder / "demos.csv", folder / "posterior.nc"
    simulate = ["simulate", "--env", env, "--trajectories", 8, "--beta", 1, "--seed", 3, "--out", demos]
    assert cli.main([str(arg) for arg in simulate]) == 0
    infer = ["infer", *PAPER_RUN, "--env", env, "--demos", demos, "--out", out, "--steps", 40]
    assert cli.main([str(arg) for arg in infer]) == 0
    return folder, out


def test_the_posterior_stores_the_environment_and_summarize_needs_no_env(cliff_posterior, capsys):
    _, posterior = cliff_posterior
    constant = read_posterior(posterior)["constant_data"]
    assert constant["next_state"].shape == (48, 4, 1)
    assert sorted(int(s) for s in constant["true_constraints"].values.nonzero()[0]) == list(range(37, 47))
    status, text, err = run(capsys, "summarize", posterior)
    assert status == 0, err
    assert "Metrics against 10 true constraints" in text


def test_plot_needs_no_env(cliff_posterior, capsys):
    folder, posterior = cliff_posterior
    status, text, err = run(capsys, "plot", posterior, "--out", folder / "figures", "--dpi", 40)
    assert status == 0, err
    for name in OUTPUT_FILES:
        assert (folder / "figures" / name).read_bytes().startswith(b"\x89PNG")


def test_a_bad_gymnasium_env_fails_in_one_line_before_compiling(tmp_path, capsys):
    env = tmp_path / "env.json"
    env.write_text(json.dumps({**CLIFF_SPEC, "id": "CartPole-v1"}))
    demos = tmp_path / "demos.csv"
    demos.write_text("state,action\n36,0\n")
    status, _, err = run(capsys, "infer", "--env", env, "--demos", demos, "--out", tmp_path / "p.nc")
    assert_one_line_error(status, err, f"{env}: id: 'CartPole-v1' is not one of Gymnasium's toy-text environments")
    assert "compiling" not in err and not (tmp_path / "p.nc").exists()
