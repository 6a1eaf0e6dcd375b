"""``bicrl infer``, ``summarize`` and ``predict`` with feature constraints (ENV.json ``constraint_on: "feature"``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bicrl.io import read_posterior
from bicrl.samplers.registry import KERNELS
from tests.cli.helpers import ENV_SPEC, PAPER_RUN, assert_one_line_error, run, write_problem

STEPS = 200
NAMES = ["lava", "grass", "mud"]
# The 3 x 3 grid's states (row-major): lava on the centre, grass on the top row's right, mud below.
FEATURES = [[0, 0, 0], [0, 0, 0], [0, 1, 0], [0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [0, 0, 0]]
FEATURE_SPEC = {
    **ENV_SPEC,
    "features": FEATURES,
    "feature_names": NAMES,
    "constraint_on": "feature",
    "true_constraints": ["lava"],
}
# A new layout with the same features: lava on two cells, grass on one, nothing on the rest.
OTHER_SPEC = {
    "type": "gridworld",
    "rows": 2,
    "cols": 2,
    "goal": [[0, 0]],
    "start": [[1, 1]],
    "features": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 1]],
    "feature_names": NAMES,
}


@pytest.fixture
def problem(tmp_path):
    files = write_problem(tmp_path)
    files["env"].write_text(json.dumps(FEATURE_SPEC))
    files["other"] = tmp_path / "other.json"
    files["other"].write_text(json.dumps(OTHER_SPEC))
    return files


def _infer(capsys, problem, *options):
    path = problem["folder"] / "posterior.nc"
    return (*run(capsys, "infer", "--env", problem["env"], "--demos", problem["demos"], "--out", path, *options), path)


def test_infer_summarize_and_predict_a_new_layout(capsys, problem):
    status, _, err, path = _infer(capsys, problem, *PAPER_RUN, "--steps", str(STEPS))
    assert status == 0, err
    tree = read_posterior(path)
    constraints = tree["posterior"]["constraints"]
    assert constraints.dims == ("chain", "draw", "feature") and constraints.shape == (1, STEPS, 3)
    assert constraints.coords["feature"].values.tolist() == NAMES

    status, out, err = run(capsys, "summarize", path, "--env", problem["env"])
    assert status == 0, err
    assert "Posterior mean P(constraint | D) per feature:" in out and "lava" in out
    assert "Metrics against 1 true constraints" in out

    map_path = problem["folder"] / "map.csv"
    status, out, err = run(capsys, "predict", "--posterior", path, "--env", problem["other"], "--out", map_path)
    assert status == 0, err
    assert "Posterior-predictive P(constraint | D) (2 x 2):" in out
    rows = map_path.read_text().splitlines()
    assert rows[0] == "row,col,state,probability" and len(rows) == 5
    probability = np.array([float(row.split(",")[-1]) for row in rows[1:]])
    draws = constraints.values.reshape(-1, 3)
    expected = np.mean((draws @ np.array(OTHER_SPEC["features"]).T) > 0, axis=0)
    np.testing.assert_allclose(probability, expected, rtol=0, atol=0)
    assert probability[0] == 0.0  # a state with no feature is never constrained

    json_path = problem["folder"] / "map.json"
    status, _, err = run(capsys, "predict", "--posterior", path, "--env", problem["other"], "--out", json_path)
    assert status == 0, err
    assert json.loads(json_path.read_text()) == {"grid_shape": [2, 2], "probability": expected.tolist()}

    # Commands not implemented for feature constraints say so, naming the file and field.
    status, _, err = run(capsys, "plot", path, "--out", problem["folder"] / "figures")
    assert_one_line_error(status, err, f"{path}: posterior/constraints: feature constraints are not implemented")
    status, _, err = run(capsys, "plan", "--posterior", path, "--out", problem["folder"] / "policy.json")
    assert_one_line_error(status, err, f"{path}: posterior/constraints: feature constraints are not implemented")
    status, _, err = run(capsys, "compare", "--env", problem["env"], "--demos", problem["demos"])
    assert_one_line_error(status, err, f'{problem["env"]}: constraint_on: "feature" is not implemented for bicrl')

    renamed = problem["folder"] / "renamed.json"
    renamed.write_text(json.dumps({**OTHER_SPEC, "feature_names": ["lava", "sand", "mud"]}))
    status, _, err = run(capsys, "predict", "--posterior", path, "--env", renamed)
    assert_one_line_error(status, err, f"{renamed}: feature_names: ['lava', 'sand', 'mud'] differ from {path}'s")
    status, _, err = run(capsys, "summarize", path, "--env", renamed)
    assert_one_line_error(status, err, f"{renamed}: feature_names: ['lava', 'sand', 'mud'] are not the features of")


@pytest.mark.parametrize("sampler", [name for name, spec in KERNELS.items() if not spec.feature_constraints])
def test_a_sampler_without_feature_constraints_is_refused_before_compiling(capsys, problem, sampler):
    status, _, err, path = _infer(capsys, problem, "--sampler", sampler)
    assert_one_line_error(status, err, f"--sampler: {sampler} does not sample feature constraints ({problem['env']}")
    assert "compiling" not in err and not path.exists()


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        ({"features": [[0, 1, 0]] * 8}, "features: matrix must have shape (9, K)"),
        ({"features": [[0, 2, 0]] * 9}, "features: matrix entries must be 0 or 1, got 2"),
        ({"features": [[True, False, False]] * 9}, "features: must be a nested list of 0/1"),
        ({"feature_names": ["lava", "lava", "mud"]}, "feature_names: names must be unique"),
        ({"feature_names": ["lava", "grass"]}, "feature_names: names must be 3 non-empty strings"),
        ({"feature_names": ["lava", 3, "mud"]}, "feature_names: names must be 3 non-empty strings"),
        ({"constraint_on": "cell"}, "constraint_on: must be one of state, feature, state_action, got 'cell'"),
        ({"true_constraints": ["rock"]}, "true_constraints: unknown feature 'rock'"),
        ({"true_constraints": [[1, 1]]}, "true_constraints: with constraint_on feature, must list feature names"),
    ],
)
def test_bad_feature_keys_are_one_line_errors_naming_the_file_and_field(capsys, problem, change, fragment):
    problem["env"].write_text(json.dumps({**FEATURE_SPEC, **change}))
    status, _, err, path = _infer(capsys, problem, *PAPER_RUN)
    assert_one_line_error(status, err, f"{problem['env']}: {fragment}")
    assert "compiling" not in err and not path.exists()


def test_feature_constraints_need_a_feature_matrix(capsys, problem):
    spec = {key: value for key, value in FEATURE_SPEC.items() if key not in ("features", "feature_names")}
    problem["env"].write_text(json.dumps({**spec, "true_constraints": [[1, 1]]}))
    status, _, err, _ = _infer(capsys, problem, *PAPER_RUN)
    assert_one_line_error(status, err, f'{problem["env"]}: constraint_on: "feature" needs a "features" matrix')


def test_predict_refuses_a_layout_without_features_and_a_posterior_over_states(capsys, problem):
    problem["env"].write_text(json.dumps(ENV_SPEC))
    status, _, err, path = _infer(capsys, problem, *PAPER_RUN, "--steps", "20")
    assert status == 0, err
    status, _, err = run(capsys, "predict", "--posterior", path, "--env", problem["other"])
    assert_one_line_error(status, err, f"{path}: posterior/constraints: not feature constraints")
    status, _, err = run(capsys, "predict", "--posterior", path, "--env", problem["env"])
    assert_one_line_error(status, err, f"{problem['env']}: features: missing")
    status, _, err = run(capsys, "predict", "--posterior", path, "--env", problem["other"], "--out", "map.txt")
    assert_one_line_error(status, err, "--out: must end in .csv or .json, got map.txt")


def test_predict_refuses_to_overwrite_its_posterior(capsys, problem):
    posterior = problem["folder"] / "posterior.nc"
    posterior.write_text("x")
    status, _, err = run(capsys, "predict", "--posterior", posterior, "--env", problem["other"], "--out", posterior)
    assert_one_line_error(status, err, "is the same file as the input --posterior")
    assert posterior.read_text() == "x"


@pytest.mark.slow
def test_an_interrupted_run_with_feature_constraints_resumes_to_the_same_draws(problem):
    from tests.cli.test_cli_checkpoint import interrupted_run_resumes_to_the_reference

    resumed = interrupted_run_resumes_to_the_reference(
        problem["env"], problem["demos"], problem["folder"], ("--checkpoint-every", "20")
    )
    assert resumed["posterior"]["constraints"].dims == ("chain", "draw", "feature")
