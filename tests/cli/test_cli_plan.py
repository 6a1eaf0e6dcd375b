"""``bicrl plan``: POLICY.json from a posterior, round trips, errors naming the file and field."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bicrl.analysis.convert import samples_to_datatree
from bicrl.analysis.model_groups import constant_data_group
from bicrl.io import POLICY_FORMAT, posterior_attributes, read_environment, write_posterior
from tests.cli.helpers import ENV_SPEC, PAPER_RUN, assert_one_line_error, run, write_problem

CHAINS, DRAWS = 2, 20
# A 3 x 3 grid whose shortcut (0, 1) from the start (0, 2) to the goal (0, 0) is constrained in 30% of the draws.
RISKY_SPEC = {
    "type": "gridworld",
    "rows": 3,
    "cols": 3,
    "goal": [[0, 0]],
    "start": [[0, 2]],
    "slip": 0.1,
    "true_constraints": [[0, 1]],
    "true_penalty": -5.0,
}


def risky_posterior(environment):
    """A posterior by hand: state 1 constrained in the first 6 draws of each chain, penalty -3."""
    constraints = np.zeros((CHAINS, DRAWS, 9), np.int32)
    constraints[:, :6, 1] = 1
    samples = {"constraints": constraints, "penalty": np.full((CHAINS, DRAWS), -3.0, np.float32)}
    stats = {"lp": -np.arange(CHAINS * DRAWS, dtype=float).reshape(CHAINS, DRAWS)}
    attrs = posterior_attributes(sampler="gridwalk", settings={}, seed=0, grid_shape=(3, 3), n_states=9)
    tree = samples_to_datatree(samples, stats, grid_shape=(3, 3), attrs=attrs)
    tree["constant_data"] = constant_data_group(environment)
    return tree


@pytest.fixture(scope="module")
def risky(tmp_path_factory):
    folder = tmp_path_factory.mktemp("plan")
    env = folder / "env.json"
    env.write_text(json.dumps(RISKY_SPEC))
    posterior = folder / "posterior.nc"
    write_posterior(posterior, risky_posterior(read_environment(env)))
    return {"folder": folder, "env": env, "posterior": posterior}


def test_plan_writes_the_bayes_optimal_policy(risky, capsys, tmp_path):
    out = tmp_path / "policy.json"
    status, stdout, err = run(capsys, "plan", "--posterior", risky["posterior"], "--out", out)
    assert status == 0, err
    assert "| Bayes-optimal (posterior-mean reward) |" in stdout and "| MAP only |" in stdout
    document = json.loads(out.read_text())
    assert document["format"] == POLICY_FORMAT
    assert document["method"] == "bayes_optimal"
    assert document["risk"] is None and document["lagrange_multiplier"] is None
    assert (document["draws"], document["chains"], document["grid_shape"]) == (CHAINS * DRAWS, CHAINS, [3, 3])
    assert len(document["actions"]) == 9 and document["terminal"] == [0]
    assert document["action_names"][2] == "left"  # along the shortcut: it pays in 70% of the draws
    metrics = document["metrics"]
    assert metrics["start_states"] == [2]
    assert metrics["violation_probability"][0] == pytest.approx(0.3, abs=0.05)
    assert metrics["true_violation_probability"][0] > 0.9
    assert [entry["method"] for entry in document["comparison"]] == ["bayes_optimal", "map", "mean_threshold", "truth"]


def test_plan_with_a_risk_writes_the_chance_constrained_policy_and_a_plot(risky, capsys, tmp_path):
    out, plot = tmp_path / "policy.json", tmp_path / "plan.png"
    status, stdout, err = run(
        capsys, "plan", "--posterior", risky["posterior"], "--out", out, "--risk", "0.02", "--plot", plot
    )
    assert status == 0, err
    assert "chance-constrained (delta 0.02)" in stdout
    document = json.loads(out.read_text())
    assert document["method"] == "chance_constrained"
    assert document["risk"] == 0.02 and document["feasible"] is True and document["lagrange_multiplier"] > 0
    assert document["metrics"]["violation_probability"][0] <= 0.02
    assert document["metrics"]["mean_over_starts"]["true_violation_probability"] < 0.3
    bayes = next(entry for entry in document["comparison"] if entry["method"] == "bayes_optimal")
    assert document["metrics"]["expected_return"][0] < bayes["metrics"]["expected_return"][0]
    assert plot.read_bytes().startswith(b"\x89PNG")


def test_plan_reports_an_infeasible_risk_and_still_writes_the_least_risky_policy(tmp_path, capsys):
    environment = read_environment_of(tmp_path, {**RISKY_SPEC, "start": [[0, 1]]})  # starting on the risky state
    posterior = tmp_path / "posterior.nc"
    write_posterior(posterior, risky_posterior(environment))
    out = tmp_path / "policy.json"
    status, _, err = run(capsys, "plan", "--posterior", posterior, "--out", out, "--risk", "0.1")
    assert status == 0
    assert err.startswith("bicrl: warning: --risk 0.1: no policy found") and "P = 0.3" in err
    document = json.loads(out.read_text())
    assert document["feasible"] is False
    assert document["metrics"]["violation_probability"] == [pytest.approx(0.3)]


def read_environment_of(folder, spec):
    env = folder / "env.json"
    env.write_text(json.dumps(spec))
    return read_environment(env)


def test_plan_within_a_horizon_counts_fewer_violations(risky, capsys, tmp_path):
    whole, short = tmp_path / "whole.json", tmp_path / "short.json"
    assert run(capsys, "plan", "--posterior", risky["posterior"], "--out", whole)[0] == 0
    assert run(capsys, "plan", "--posterior", risky["posterior"], "--out", short, "--horizon", "0")[0] == 0
    assert json.loads(short.read_text())["horizon"] == 0
    assert json.loads(short.read_text())["metrics"]["violation_probability"] == [0.0]  # the start is free
    assert json.loads(whole.read_text())["metrics"]["violation_probability"][0] > 0.2


def test_plan_needs_the_environment_when_the_posterior_lacks_it(risky, capsys, tmp_path):
    from bicrl.io import read_posterior

    bare = tmp_path / "bare.nc"
    write_posterior(bare, read_posterior(risky["posterior"]).drop_nodes("constant_data"))
    out = tmp_path / "policy.json"
    status, _, err = run(capsys, "plan", "--posterior", bare, "--out", out)
    assert_one_line_error(status, err, f"{bare}: constant_data: no such group")
    assert not out.exists()
    status, _, err = run(capsys, "plan", "--posterior", bare, "--out", out, "--env", risky["env"])
    assert status == 0, err
    with_env = json.loads(out.read_text())
    assert with_env["metrics"]["true_violation_probability"] is not None


def test_plan_names_a_damaged_environment_variable(risky, capsys, tmp_path):
    from bicrl.io import read_posterior

    tree = read_posterior(risky["posterior"])
    data = tree["constant_data"].to_dataset()
    tree["constant_data"] = data.assign(transition_probability=data["transition_probability"] * 2)
    damaged = tmp_path / "damaged.nc"
    write_posterior(damaged, tree)
    status, _, err = run(capsys, "plan", "--posterior", damaged, "--out", tmp_path / "policy.json")
    assert_one_line_error(status, err, f"{damaged}: constant_data/transition_probability: prob must lie in [0, 1]")


def test_plan_refuses_an_environment_of_another_size(risky, capsys, tmp_path):
    env = tmp_path / "env.json"
    env.write_text(json.dumps({**ENV_SPEC, "rows": 4}))
    status, _, err = run(capsys, "plan", "--posterior", risky["posterior"], "--out", tmp_path / "p.json", "--env", env)
    assert_one_line_error(
        status, err, f"{env}: does not match {risky['posterior']} (its posterior is over a 3 x 3 grid)"
    )


@pytest.mark.parametrize(
    ("extra", "fragment"),
    [
        (["--risk", "1.5"], "--risk"),
        (["--draws", "0"], "--draws"),
        (["--horizon", "-1"], "--horizon"),
        (["--plot", "plan.txt"], "must end in .png, .pdf, .svg"),
    ],
)
def test_plan_refuses_bad_options_before_any_work(risky, capsys, tmp_path, extra, fragment):
    extra = [str(tmp_path / value) if value == "plan.txt" else value for value in extra]
    status, _, err = run(capsys, "plan", "--posterior", risky["posterior"], "--out", tmp_path / "policy.json", *extra)
    assert_one_line_error(status, err, fragment)
    assert not (tmp_path / "policy.json").exists()


def test_plan_refuses_to_overwrite_its_inputs(risky, capsys, tmp_path):
    before = risky["posterior"].read_bytes()
    status, _, err = run(capsys, "plan", "--posterior", risky["posterior"], "--out", risky["posterior"])
    assert_one_line_error(status, err, "is the same file as the input --posterior")
    status, _, err = run(
        capsys, "plan", "--posterior", risky["posterior"], "--out", tmp_path / "p.json", "--plot", risky["posterior"]
    )
    assert_one_line_error(status, err, "is the same file as the input --posterior")
    status, _, err = run(
        capsys, "plan", "--posterior", risky["posterior"], "--env", risky["env"], "--out", risky["env"]
    )
    assert_one_line_error(status, err, "is the same file as the input --env")
    assert risky["posterior"].read_bytes() == before
    assert json.loads(risky["env"].read_text()) == RISKY_SPEC


def test_plan_of_a_posterior_from_infer(tmp_path, capsys):
    files = write_problem(tmp_path)
    posterior, out = tmp_path / "posterior.nc", tmp_path / "policy.json"
    status, _, err = run(
        capsys,
        "infer",
        *PAPER_RUN,
        "--env",
        files["env"],
        "--demos",
        files["demos"],
        "--out",
        posterior,
        "--steps",
        "200",
    )
    assert status == 0, err
    status, stdout, err = run(capsys, "plan", "--posterior", posterior, "--out", out, "--risk", "0.5")
    assert status == 0, err
    document = json.loads(out.read_text())
    assert document["draws"] == 200 and len(document["actions"]) == 9
    assert document["metrics"]["true_return"] is not None  # ENV_SPEC's truth is stored in the posterior
    assert "true constraints (oracle)" in stdout


def test_plan_removes_what_a_killed_run_left_and_refuses_a_second_writer(risky, capsys, tmp_path):
    from bicrl.io.output_lock import output_lock

    out = tmp_path / "policy.json"
    stale = tmp_path / ".policy.abcd1234.tmp.json"  # as atomic_write names its temporaries
    stale.write_text("half a policy")
    assert run(capsys, "plan", "--posterior", risky["posterior"], "--out", out)[0] == 0
    assert not stale.exists() and json.loads(out.read_text())["format"] == POLICY_FORMAT
    with output_lock(out):
        status, _, err = run(capsys, "plan", "--posterior", risky["posterior"], "--out", out, "--risk", "0.1")
    assert_one_line_error(status, err, f"--out: {out} is being written by another bicrl process")
    assert json.loads(out.read_text())["method"] == "bayes_optimal"
