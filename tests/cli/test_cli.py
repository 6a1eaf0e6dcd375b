"""The ``bicrl`` command line, run in-process through :func:`bicrl.cli.main`."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from bicrl import cli
from bicrl.cli import demo
from bicrl.cli.options import DEFAULT_SAMPLER
from bicrl.cli.report import format_grid
from bicrl.io import read_posterior
from bicrl.samplers import registry
from bicrl.samplers.registry import KERNELS
from tests.cli.helpers import ENV_SPEC, PAPER_RUN, assert_one_line_error, run

STEPS = "300"
SEED = "7"


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """ENV.json -> simulate -> infer, once for the module (sampling compiles for seconds)."""
    folder = tmp_path_factory.mktemp("pipeline")
    env = folder / "env.json"
    env.write_text(json.dumps(ENV_SPEC))
    demos = folder / "demos.csv"
    posterior = folder / "posterior.nc"
    results = {}
    results["simulate"] = cli.main(
        ["simulate", "--env", str(env), "--trajectories", "10", "--beta", "1", "--seed", "0", "--out", str(demos)]
    )
    results["infer"] = cli.main(
        [
            "infer",
            *PAPER_RUN,
            "--env",
            str(env),
            "--demos",
            str(demos),
            "--out",
            str(posterior),
            "--steps",
            STEPS,
            "--seed",
            SEED,
        ]
    )
    return {"folder": folder, "env": env, "demos": demos, "posterior": posterior, **results}


def test_simulate_then_infer_then_summarize(pipeline, capsys):
    assert pipeline["simulate"] == 0
    assert pipeline["infer"] == 0
    assert pipeline["demos"].read_text().startswith("row,col,action,trajectory\n")
    tree = read_posterior(pipeline["posterior"])
    assert tree["posterior"]["constraints"].shape == (1, int(STEPS), 3, 3)
    attrs = tree.attrs
    assert attrs["sampler"] == "gridwalk"
    assert (attrs["steps"], attrs["warmup"], attrs["chains"], attrs["seed"]) == (int(STEPS), 0, 1, int(SEED))
    assert (attrs["flip_ratio"], attrs["step_size"], attrs["beta"]) == (20.0, 1.0, 1.0)
    assert attrs["penalty_prior"] == "Uniform(-30, 0)"
    assert attrs["constraint_prior"] == "Bernoulli(0.5)"
    assert attrs["init"] == "all_off"
    assert (attrs["grid_rows"], attrs["grid_cols"]) == (3, 3)
    assert attrs["bicrl_version"]

    status, out, err = run(capsys, "summarize", pipeline["posterior"], "--env", pipeline["env"])
    assert status == 0, err
    assert "penalty" in out and "ess_bulk" in out and "r_hat" in out
    assert "Posterior mean P(constraint | D) (3 x 3):" in out
    assert "TPR" in out and "MAP" in out and "top-1 by posterior mean" in out
    map_lines = out.split("(3 x 3):\n")[1].splitlines()[:3]
    assert all(len(line.split()) == 3 for line in map_lines)


def test_the_posterior_file_holds_the_model_groups_and_summarize_needs_no_env(pipeline, capsys, tmp_path):
    tree = read_posterior(pipeline["posterior"])
    for group in ("prior", "observed_data", "log_likelihood", "pair_log_likelihood", "constant_data"):
        assert group in tree.children, group
    n_pairs = tree["observed_data"].sizes["pair"]
    assert tree["log_likelihood"]["demonstrations"].shape == (1, int(STEPS), 10)
    assert tree["pair_log_likelihood"]["demonstrations"].shape == (1, int(STEPS), n_pairs)
    truth = np.zeros((3, 3), dtype=int)
    for row, col in ENV_SPEC["true_constraints"]:
        truth[row, col] = 1
    np.testing.assert_array_equal(tree["constant_data"]["true_constraints"].values, truth)

    _, with_env, _ = run(capsys, "summarize", pipeline["posterior"], "--env", pipeline["env"])
    status, without_env, err = run(capsys, "summarize", pipeline["posterior"])
    assert status == 0, err
    assert "TPR" in without_env
    assert without_env == with_env  # the stored environment's truth, the same metrics

    # A posterior without a stored truth (written before it was stored) prints no metrics.
    from bicrl.io import write_posterior

    bare = tmp_path / "bare.nc"
    write_posterior(bare, tree.drop_nodes("constant_data"))
    status, out, _ = run(capsys, "summarize", bare)
    assert status == 0
    assert "penalty" in out
    assert "TPR" not in out


def test_same_seed_gives_identical_draws(pipeline, capsys, tmp_path):
    again = tmp_path / "again.nc"
    status, _, err = run(
        capsys,
        "infer",
        *PAPER_RUN,
        "--env",
        pipeline["env"],
        "--demos",
        pipeline["demos"],
        "--out",
        again,
        "--steps",
        STEPS,
        "--seed",
        SEED,
    )
    assert status == 0, err
    first, second = read_posterior(pipeline["posterior"]), read_posterior(again)
    for name in ("constraints", "penalty"):
        np.testing.assert_array_equal(first["posterior"][name].values, second["posterior"][name].values)
    np.testing.assert_array_equal(first["sample_stats"]["lp"].values, second["sample_stats"]["lp"].values)


@pytest.fixture
def no_sampling(monkeypatch):
    """Fail the test if a command gets as far as sampling (validation must come first)."""

    def refuse(*args, **kwargs):
        raise AssertionError("sampling started although the input was bad")

    monkeypatch.setattr(registry, "run_sampler", refuse)


BAD_INFER = [
    (["--penalty-prior", "Uniform(-30,"], "--penalty-prior: "),
    (["--penalty-prior", "Normal(0, 1)"], "--penalty-prior: "),
    (["--penalty-prior", "Uniform(-30, x)"], "--penalty-prior: "),
    (["--constraint-prior", "Gamma(1, 1)"], "--constraint-prior: "),
    (["--constraint-prior", "Bernoulli(1.5)"], "--constraint-prior: "),
    (["--steps", "0"], "--steps: "),
    (["--steps", "many"], "--steps: "),
    (["--chains", "0"], "--chains: "),
    (["--seed", "-1"], "--seed: "),
    (["--seed", str(2**32)], "--seed: "),
    (["--beta", "nan"], "--beta: "),
    (["--flip-ratio", "0"], "--flip-ratio: "),
    (["--step-size", "inf"], "--step-size: "),
    (["--sampler", "nuts"], "--sampler: "),
    (["--init", "random"], "--init: "),
    (["--bogus"], "unrecognized arguments"),
]


@pytest.mark.parametrize(("options", "fragment"), BAD_INFER)
def test_bad_infer_option_fails_cleanly(pipeline, capsys, tmp_path, no_sampling, options, fragment):
    out = tmp_path / "posterior.nc"
    out.write_bytes(b"precious")
    argv = ["infer", *PAPER_RUN, "--env", pipeline["env"], "--demos", pipeline["demos"], "--out", out, *options]
    status, _, err = run(capsys, *argv)
    assert_one_line_error(status, err, fragment)
    assert out.read_bytes() == b"precious"
    assert os.listdir(tmp_path) == ["posterior.nc"]


BAD_FILES = [
    ("demos.csv", b"row,col,action\n2,2,0\n9,0,1\n", "demos.csv: line 3: row 9 out of range"),
    ("demos.csv", b"", "demos.csv: line 1: the file is empty"),
    ("demos.csv", b"state,action\n", "demos.csv: line 2: no state-action pairs"),
    ("demos.csv", b"state,action\n1,\xff\n", "demos.csv: line 2: not valid UTF-8"),
    ("env.json", json.dumps({**ENV_SPEC, "gamma": float("nan")}).encode(), "env.json: gamma: must be finite"),
    ("env.json", json.dumps({**ENV_SPEC, "gamma": 1.0}).encode(), "env.json: gamma: must lie in (0, 1)"),
    ("env.json", json.dumps({**ENV_SPEC, "colour": "red"}).encode(), "env.json: colour: unknown key"),
    ("env.json", json.dumps({**ENV_SPEC, "goal": [[3, 0]]}).encode(), "env.json: goal: cell [3, 0] is off"),
    ("env.json", b"{", "env.json: invalid JSON"),
]


@pytest.mark.parametrize(("name", "content", "fragment"), BAD_FILES)
def test_bad_input_file_fails_cleanly(pipeline, capsys, tmp_path, no_sampling, name, content, fragment):
    files = {"env.json": pipeline["env"], "demos.csv": pipeline["demos"]}
    files[name] = tmp_path / name
    files[name].write_bytes(content)
    out = tmp_path / "posterior.nc"
    out.write_bytes(b"precious")
    status, _, err = run(
        capsys, "infer", *PAPER_RUN, "--env", files["env.json"], "--demos", files["demos.csv"], "--out", out
    )
    assert_one_line_error(status, err, fragment)
    assert out.read_bytes() == b"precious"
    assert sorted(os.listdir(tmp_path)) == sorted([name, "posterior.nc"])


def test_missing_input_files_and_output_folder(pipeline, capsys, tmp_path, no_sampling):
    status, _, err = run(
        capsys,
        "infer",
        *PAPER_RUN,
        "--env",
        pipeline["env"],
        "--demos",
        tmp_path / "absent.csv",
        "--out",
        tmp_path / "p.nc",
    )
    assert_one_line_error(status, err, "absent.csv: cannot read")
    status, _, err = run(
        capsys,
        "infer",
        *PAPER_RUN,
        "--env",
        tmp_path / "absent.json",
        "--demos",
        pipeline["demos"],
        "--out",
        tmp_path / "p.nc",
    )
    assert_one_line_error(status, err, "absent.json: cannot read")
    status, _, err = run(
        capsys,
        "infer",
        *PAPER_RUN,
        "--env",
        pipeline["env"],
        "--demos",
        pipeline["demos"],
        "--out",
        tmp_path / "no" / "p.nc",
    )
    assert_one_line_error(status, err, "--out: folder")
    assert os.listdir(tmp_path) == []


def test_simulate_needs_the_truth(capsys, tmp_path):
    env = tmp_path / "env.json"
    env.write_text(json.dumps({key: value for key, value in ENV_SPEC.items() if key != "true_penalty"}))
    out = tmp_path / "demos.csv"
    argv = ["simulate", "--env", env, "--trajectories", "3", "--beta", "1", "--seed", "0", "--out", out]
    status, _, err = run(capsys, *argv)
    assert_one_line_error(status, err, "env.json: true_penalty: needed to simulate")
    assert not out.exists()
    status, _, err = run(capsys, *argv[:-4], "--seed", "0")
    assert_one_line_error(status, err, "--out")


def test_summarize_errors(pipeline, capsys, tmp_path):
    status, _, err = run(capsys, "summarize", tmp_path / "absent.nc")
    assert_one_line_error(status, err, "absent.nc: no such file")
    other = tmp_path / "other.json"
    other.write_text(json.dumps({**ENV_SPEC, "rows": 4}))
    status, _, err = run(capsys, "summarize", pipeline["posterior"], "--env", other)
    assert_one_line_error(status, err, "other.json: does not match")


def test_usage_errors_and_help(capsys):
    status, _, err = run(capsys)
    assert_one_line_error(status, err, "a command is required")
    status, _, err = run(capsys, "fly")
    assert_one_line_error(status, err, "invalid choice")
    status, out, _ = run(capsys, "infer", *PAPER_RUN, "--help")
    assert status == 0
    assert "--penalty-prior" in out


def _check_demo_output(out, text, steps):
    assert sorted(os.listdir(out)) == ["figure1.png", "posterior.nc", "summary.csv"]
    assert (out / "figure1.png").read_bytes().startswith(b"\x89PNG")
    assert any(line.startswith("penalty,") for line in (out / "summary.csv").read_text().splitlines())
    tree = read_posterior(out / "posterior.nc")
    assert tree["posterior"]["constraints"].shape == (4, steps, 8, 10)
    assert tree.attrs["steps"] == steps and tree.attrs["sampler"] == "gibbs"
    for fragment in ("ArviZ summary", "penalty", "(8 x 10):", "Metrics against 6 true constraints", "TPR", "FPR"):
        assert fragment in text
    assert "MAP (penalty" in text and "top-6 by posterior mean" in text
    assert "Convergence: worst split R-hat" in text and "the paper's Grid Walk" in text
    assert "Wall time:" in text and "sampling" in text
    map_lines = text.split("(8 x 10):\n")[1].splitlines()[:8]
    assert all(len(line.split()) == 10 for line in map_lines)
    return tree


def test_demo_writes_the_figure1_outputs(capsys, tmp_path, monkeypatch):
    # The output's form, on a short run (the full demo is test_demo_converges, slow).
    spec = KERNELS[DEFAULT_SAMPLER]
    monkeypatch.setitem(KERNELS, DEFAULT_SAMPLER, spec._replace(default_samples=30, default_warmup=10))
    monkeypatch.setattr(demo, "DEMO_PAPER_MAX_STEPS", 100)
    out = tmp_path / "demo"
    status, text, err = run(capsys, "demo", "--out", out)
    assert status == 0, err
    _check_demo_output(out, text, 30)
    assert "4 chains x 100 steps" in text


@pytest.mark.slow
def test_demo_converges(capsys, tmp_path):
    out = tmp_path / "demo"
    status, text, err = run(capsys, "demo", "--out", out)
    assert status == 0, err
    tree = _check_demo_output(out, text, KERNELS[DEFAULT_SAMPLER].default_samples)
    assert "Verdict: converged" in text
    assert tree.attrs["convergence"] == "converged"
    assert tree.attrs["convergence_max_rhat"] <= 1.01 and tree.attrs["convergence_min_ess_bulk"] >= 400


def test_init_choices_match_the_samplers():
    from bicrl.samplers import INIT_STRATEGIES

    infer = cli.build_parser()._subparsers._group_actions[0].choices["infer"]
    (init,) = [action for action in infer._actions if action.dest == "init"]
    assert tuple(init.choices) == INIT_STRATEGIES


def test_simulate_tabular_writes_state_action_form(capsys, tmp_path):
    from bicrl.io import read_demonstrations, read_environment

    spec = {
        "type": "tabular",
        "transitions": [[[1.0, 0.0, 0.0]] * 2, [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]],
        "rewards": [1.0, -1.0, -1.0],
        "terminal": [0],
        "start": [2],
        "gamma": 0.9,
        "true_constraints": [],
        "true_penalty": -5.0,
    }
    env = tmp_path / "env.json"
    env.write_text(json.dumps(spec))
    out = tmp_path / "demos.csv"
    status, text, err = run(
        capsys, "simulate", "--env", env, "--trajectories", 4, "--beta", 2, "--seed", 1, "--out", out
    )
    assert status == 0, err
    assert "4 trajectories" in text
    assert out.read_text().startswith("state,action,trajectory\n")
    demonstrations = read_demonstrations(out, read_environment(env))
    assert set(np.asarray(demonstrations.trajectory).tolist()) <= {0, 1, 2, 3}


def test_tabular_probabilities_print_one_state_a_line():
    assert format_grid([0.25, 1.0], None).splitlines() == ["  state 0: 0.25", "  state 1: 1.00"]
    assert format_grid([0.0, 0.5, 1.0, 0.125], (2, 2)).splitlines() == ["  0.00 0.50", "  1.00 0.12"]
