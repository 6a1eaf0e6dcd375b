"""``bicrl infer --positions``: continuous trajectories as the data of a point-mass run."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from bicrl import cli
from bicrl.cli.infer import POSITIONS_BETA, POSITIONS_GIBBS_STEPS
from bicrl.cli.options import parse_priors
from bicrl.io import read_environment, read_posterior
from bicrl.io.positions import read_position_files
from bicrl.model.positions import positions_to_demonstrations
from bicrl.samplers import registry
from tests.cli.helpers import PAPER_RUN, assert_one_line_error, run

HUMAN_DATA = Path(__file__).resolve().parents[2] / "paper_figures" / "data" / "human_navigation"
HUMAN_GLOB = str(HUMAN_DATA / "*.csv")
# The human experiment's discretisation (paper_figures/human_demos.py), kept small for a short run.
POINTMASS_SPEC = {"type": "pointmass", "n_grid": 12, "speeds": [0.05, 0.1, 0.15, 0.2], "bounds": [[0, 0], [1, 1]]}
GRID_SPEC = {"type": "gridworld", "rows": 3, "cols": 3, "goal": [[0, 0]], "start": [[2, 2]]}
STEPS = 40


def write_json(path, spec):
    path.write_text(json.dumps(spec))
    return path


@pytest.fixture(scope="module")
def human_run(tmp_path_factory):
    """``bicrl infer --positions`` on the 19 recorded human trajectories, once for the module."""
    folder = tmp_path_factory.mktemp("human")
    env = write_json(folder / "pointmass.json", POINTMASS_SPEC)
    out = folder / "posterior.nc"
    argv = [
        "infer",
        *PAPER_RUN,
        "--env",
        env,
        "--positions",
        HUMAN_GLOB,
        "--out",
        out,
        "--steps",
        STEPS,
        "--beta",
        "10",
    ]
    status = cli.main([str(arg) for arg in [*argv, "--seed", "3"]])
    return {"status": status, "env": env, "out": out}


def test_human_positions_give_a_posterior_with_positions(human_run):
    assert human_run["status"] == 0
    environment = read_environment(human_run["env"])
    tree = read_posterior(human_run["out"])
    constraints = tree["posterior"]["constraints"]
    assert constraints.shape == (1, STEPS, 12, 12)
    np.testing.assert_allclose(constraints.coords["x"].values.reshape(-1), environment.positions[:, 0])
    np.testing.assert_allclose(constraints.coords["y"].values.reshape(-1), environment.positions[:, 1])
    assert tree.attrs["demonstrations"] == f"positions {HUMAN_GLOB}"
    assert tree.attrs["beta"] == 10.0
    assert (tree.attrs["grid_rows"], tree.attrs["grid_cols"]) == (12, 12)


def test_summarize_reads_a_point_mass_posterior_and_claims_no_truth(human_run, capsys):
    # Nobody said where the obstacle is: no true constraints are stored, and no metrics printed (issue 20).
    tree = read_posterior(human_run["out"])
    assert "true_constraints" not in tree["constant_data"].data_vars
    assert "true_penalty" not in tree["constant_data"].data_vars
    for extra in ([], ["--env", human_run["env"]]):
        status, out, err = run(capsys, "summarize", human_run["out"], *extra)
        assert status == 0, err
        assert "penalty" in out and "(12 x 12):" in out
        assert "Metrics against" not in out and "true constraint" not in out


def test_metrics_are_printed_against_a_disc_the_user_gave(human_run, capsys, tmp_path):
    given = {**POINTMASS_SPEC, "constraint_center": [0.5, 0.5], "constraint_radius": 0.1}
    env = write_json(tmp_path / "with_obstacle.json", given)
    status, out, err = run(capsys, "summarize", human_run["out"], "--env", env)
    assert status == 0, err
    n_inside = int(read_environment(env).true_constraints.sum())
    assert n_inside > 0 and f"Metrics against {n_inside} true constraints" in out


class StopBeforeSamplingError(Exception):
    """Raised by the recording sampler: the test has what it needs once sampling would start."""


@pytest.fixture
def recorded(monkeypatch):
    """Replace the sampler by one that records its data and stops the command."""
    calls = []

    def record(name, problem, run_settings, **settings):
        calls.append(problem.demonstrations)
        raise StopBeforeSamplingError

    monkeypatch.setattr(registry, "run_sampler", record)
    return calls


@pytest.mark.parametrize("form", ["glob", "expanded"])
def test_positions_are_the_library_ingestion_of_every_file(tmp_path, recorded, form):
    env = write_json(tmp_path / "pointmass.json", POINTMASS_SPEC)
    files = sorted(HUMAN_DATA.glob("*.csv"))
    assert len(files) == 19
    positions = [HUMAN_GLOB] if form == "glob" else files  # an unquoted glob reaches us expanded
    with pytest.raises(StopBeforeSamplingError):
        cli.main(
            [
                "infer",
                *PAPER_RUN,
                "--env",
                str(env),
                "--positions",
                *map(str, positions),
                "--out",
                str(tmp_path / "p.nc"),
            ]
        )
    (demonstrations,) = recorded
    expected = positions_to_demonstrations(read_position_files(files), read_environment(env))
    for name in ("state", "action", "trajectory"):
        np.testing.assert_array_equal(getattr(demonstrations, name), getattr(expected, name))
    assert set(np.unique(demonstrations.trajectory)) == set(range(19))


@pytest.fixture
def no_sampling(monkeypatch):
    """Fail the test if a command gets as far as sampling (validation must come first)."""

    def refuse(*args, **kwargs):
        raise AssertionError("sampling started although the input was bad")

    monkeypatch.setattr(registry, "run_sampler", refuse)


BAD_POSITION_FILES = [
    ("x,y\n0.5,0.0\n0.5,1.5\n", "line 3: position (0.5, 1.5) lies outside the unit square"),
    ("0.5,0.0\n0.5,0.1,0.2\n", "line 2: expected 2 columns x,y, got 3"),
    ("0.5,0.0\n0.5,north\n", "line 2: expected two numbers"),
    ("0.5,0.0\nnan,0.1\n", "line 2: position (nan, 0.1) is not finite"),
    ("\n\n", "line 3: no positions"),
]


@pytest.mark.parametrize(("content", "fragment"), BAD_POSITION_FILES)
def test_a_bad_position_file_fails_naming_file_and_line(capsys, tmp_path, no_sampling, content, fragment):
    data = tmp_path / "data"
    data.mkdir()
    (data / "a_good.csv").write_text("0.5,0.0\n0.5,0.5\n0.5,1.0\n")
    bad = data / "b_bad.csv"
    bad.write_text(content)
    env = write_json(tmp_path / "pointmass.json", POINTMASS_SPEC)
    out = tmp_path / "posterior.nc"
    status, _, err = run(capsys, "infer", *PAPER_RUN, "--env", env, "--positions", data / "*.csv", "--out", out)
    assert_one_line_error(status, err, f"{bad}: {fragment}")
    assert sorted(os.listdir(tmp_path)) == ["data", "pointmass.json"]  # nothing written


def test_an_existing_output_survives_a_bad_position_file(capsys, tmp_path, no_sampling):
    bad = tmp_path / "bad.csv"
    bad.write_text("0.5,-0.1\n")
    env = write_json(tmp_path / "pointmass.json", POINTMASS_SPEC)
    out = tmp_path / "posterior.nc"
    out.write_bytes(b"precious")
    status, _, err = run(capsys, "infer", *PAPER_RUN, "--env", env, "--positions", bad, "--out", out)
    assert_one_line_error(status, err, f"{bad}: line 1: position (0.5, -0.1) lies outside")
    assert out.read_bytes() == b"precious"
    assert sorted(os.listdir(tmp_path)) == ["bad.csv", "pointmass.json", "posterior.nc"]


def test_positions_usage_errors(capsys, tmp_path, no_sampling):
    point_mass = write_json(tmp_path / "pointmass.json", POINTMASS_SPEC)
    grid = write_json(tmp_path / "grid.json", GRID_SPEC)
    out = tmp_path / "posterior.nc"
    demos = tmp_path / "demos.csv"
    demos.write_text("state,action\n8,0\n")

    status, _, err = run(capsys, "infer", *PAPER_RUN, "--env", grid, "--positions", HUMAN_GLOB, "--out", out)
    assert_one_line_error(status, err, "--positions: needs a pointmass environment, ")
    assert "grid.json" in err
    status, _, err = run(capsys, "infer", *PAPER_RUN, "--env", point_mass, "--out", out)
    assert_one_line_error(status, err, "one of the arguments --demos --task --positions is required")
    status, _, err = run(
        capsys, "infer", *PAPER_RUN, "--env", point_mass, "--demos", demos, "--positions", HUMAN_GLOB, "--out", out
    )
    assert_one_line_error(status, err, "not allowed with argument")
    status, _, err = run(
        capsys, "infer", *PAPER_RUN, "--env", point_mass, "--positions", tmp_path / "none" / "*.csv", "--out", out
    )
    assert_one_line_error(status, err, "--positions: position file pattern")
    assert "matches no file" in err
    status, _, err = run(
        capsys, "infer", *PAPER_RUN, "--env", point_mass, "--positions", tmp_path / "absent.csv", "--out", out
    )
    assert_one_line_error(status, err, "--positions: position file")
    # A trajectory that never leaves its first cell gives no pair: nothing to infer from.
    still = tmp_path / "still.csv"
    still.write_text("0.5,0.0\n0.51,0.01\n")
    status, _, err = run(capsys, "infer", *PAPER_RUN, "--env", point_mass, "--positions", still, "--out", out)
    assert_one_line_error(status, err, "--positions: trajectories give no state-action pairs")
    assert not out.exists()


def test_help_documents_the_positions_rule(capsys):
    status, out, _ = run(capsys, "infer", *PAPER_RUN, "--help")
    assert status == 0
    text = " ".join(out.split())
    assert "--positions" in text and "--demos" in text
    for fragment in ("pointmass", "nearest grid state", "successor lies nearest the next position", "fastest action"):
        assert fragment in text, fragment


# --------------------------------------------------------------------------- the discretisation chosen from the data


@pytest.fixture
def recorded_problems(monkeypatch):
    """Replace the sampler by one that records the problem it gets and stops the command."""
    calls = []

    def record(name, problem, run_settings, **settings):
        calls.append(problem)
        raise StopBeforeSamplingError

    monkeypatch.setattr(registry, "run_sampler", record)
    return calls


def _infer_until_sampling(capsys, tmp_path, spec):
    env = write_json(tmp_path / "pointmass.json", spec)
    argv = ["infer", *PAPER_RUN, "--env", env, "--positions", HUMAN_GLOB, "--out", tmp_path / "p.nc"]
    with pytest.raises(StopBeforeSamplingError):
        cli.main([str(arg) for arg in argv])
    return capsys.readouterr().out


@pytest.mark.parametrize(
    ("spec", "n_grid", "n_actions", "chosen"),
    [
        # The data's square (side 1.163) in 13 cells of 0.0895 ~ the median step 0.0871; speeds 1 and 2 cells.
        ({"type": "pointmass"}, 14, 16, "14 x 14 grid (spacing 0.0895"),
        ({"type": "pointmass", "n_grid": 15}, 15, 8 * 2, "15 x 15 grid from the environment; speeds 0.0831, 0.166"),
        ({"type": "pointmass", "speeds": [0.1]}, 14, 8, "speeds from the environment"),
        # The unit square in 11 cells (the authors' grid): 1/11, 2/11.
        ({"type": "pointmass", "bounds": [[0, 0], [1, 1]]}, 12, 16, "bounds x 0 to 1, y 0 to 1 from the environment"),
        (POINTMASS_SPEC, 12, 32, None),  # all set: nothing is chosen, nothing printed
    ],
)
def test_positions_choose_what_env_json_leaves_out(
    capsys, tmp_path, recorded_problems, spec, n_grid, n_actions, chosen
):
    out = _infer_until_sampling(capsys, tmp_path, spec)
    (problem,) = recorded_problems
    assert (problem.mdp.n_states, problem.mdp.n_actions) == (n_grid * n_grid, n_actions)
    if chosen is None:
        assert "Discretisation" not in out
    else:
        (line,) = [line for line in out.splitlines() if line.startswith("Discretisation from 261 recorded steps")]
        assert chosen in line


def test_the_chosen_discretisation_is_recorded_in_the_posterior(capsys, tmp_path):
    env = write_json(tmp_path / "pointmass.json", {"type": "pointmass"})
    out = tmp_path / "posterior.nc"
    argv = ["infer", *PAPER_RUN, "--env", env, "--positions", HUMAN_GLOB, "--out", out, "--steps", 5]
    status, text, err = run(capsys, *argv)
    assert status == 0, err
    tree = read_posterior(out)
    (line,) = [line for line in text.splitlines() if line.startswith("Discretisation")]
    assert tree.attrs["discretisation"] == line
    assert tree["posterior"]["constraints"].shape[2:] == (14, 14)
    # The bounds are the data's extent plus a margin: every position lies inside, none on the edge.
    x, y = (tree["posterior"]["constraints"].coords[name].values for name in ("x", "y"))
    positions = np.concatenate(read_position_files(HUMAN_GLOB))
    assert x.min() < positions[:, 0].min() - 0.08 and x.max() > positions[:, 0].max() + 0.08
    assert y.min() < positions[:, 1].min() - 0.08 and y.max() > positions[:, 1].max() + 0.08
    # PAPER_RUN gives the constraint prior: the point-mass defaults fill in the rest, and say so.
    assert tree.attrs["constraint_prior"] == "Bernoulli(0.5)" and tree.attrs["beta"] == POSITIONS_BETA
    assert tree.attrs["penalty_prior"] == "Uniform(-31, -1)"
    assert f"point-mass defaults --beta {POSITIONS_BETA:g} --penalty-prior Uniform(-31, -1)" in tree.attrs["prior_note"]
    # Not a ground truth: the chosen grid has no obstacle in it.
    assert "true_constraints" not in tree["constant_data"].data_vars


def test_a_goal_the_chosen_grid_cannot_hold_fails_in_one_line_naming_the_choice(capsys, tmp_path, no_sampling):
    # A goal disc of radius 0.02 holds a point of the 30 x 30 default (x 14/29 is 0.017 from 0.5), none of 12 x 12.
    env = write_json(tmp_path / "pointmass.json", {"type": "pointmass", "goal_radius": 0.02})
    argv = ["infer", *PAPER_RUN, "--env", env, "--positions", HUMAN_GLOB, "--out", tmp_path / "p.nc"]
    status, _, err = run(capsys, *argv)
    assert_one_line_error(status, err, f"{env}: goal_radius: ")
    assert "Discretisation from 261 recorded steps: bounds" in err and "14 x 14 grid" in err
    assert "set n_grid, speeds and bounds in" in err


@pytest.mark.parametrize(
    ("options", "beta", "prior", "penalty_high", "noted"),
    [
        (
            [],
            POSITIONS_BETA,
            "Bernoulli(0.05)",
            -1.0,
            f"--beta {POSITIONS_BETA:g} --constraint-prior Bernoulli(0.05) (0 on the goal states) --penalty-prior "
            "Uniform(-31, -1)",
        ),
        (["--beta", "5"], 5.0, "Bernoulli(0.05)", -1.0, "--constraint-prior Bernoulli(0.05) (0 on the goal"),
        (
            ["--constraint-prior", "Beta(1, 9)"],
            POSITIONS_BETA,
            "Beta(1, 9)",
            -1.0,
            f"--beta {POSITIONS_BETA:g} --penalty-prior Uniform(-31, -1);",
        ),
        (
            ["--beta", "1", "--constraint-prior", "Beta(1, 9)", "--penalty-prior", "Uniform(-30, 0)"],
            1.0,
            "Beta(1, 9)",
            0.0,
            None,
        ),
    ],
)
def test_positions_get_point_mass_defaults_with_a_note(
    capsys, tmp_path, recorded_settings, options, beta, prior, penalty_high, noted
):
    env = write_json(tmp_path / "pointmass.json", {"type": "pointmass"})
    argv = ["infer", "--env", env, "--positions", HUMAN_GLOB, "--out", tmp_path / "p.nc", *options]
    with pytest.raises(StopBeforeSamplingError):
        cli.main([str(arg) for arg in argv])
    err = capsys.readouterr().err
    ((problem, settings),) = recorded_settings
    assert float(problem.beta) == beta
    expected = parse_priors("Uniform(-30, 0)", prior)[1]
    assert type(problem.constraint_prior) is type(expected)
    if "--constraint-prior" not in options:
        # The demonstrations end in the goal: its states are never constrained, every other one with 0.05.
        probability = np.asarray(problem.constraint_prior.probs)
        terminal = np.asarray(problem.mdp.terminal)
        assert terminal.any() and np.all(probability[terminal] == 0.0) and np.all(probability[~terminal] == 0.05)
    # A penalty above the living reward (-1) would be a bonus, not a constraint: excluded by default.
    assert float(problem.penalty_prior.high) == penalty_high
    # gibbs's penalty moves are finer on positions, and it runs longer, whatever the priors.
    assert (settings["grid_size"], settings["walk_moves"]) == (64, 4)
    assert settings["num_samples"] == POSITIONS_GIBBS_STEPS
    notes = [line for line in err.splitlines() if line.startswith("bicrl: note: recorded positions")]
    if noted is None:
        assert notes == []
    else:
        (note,) = notes
        assert f"point-mass defaults {noted}" in note


def test_demonstrations_keep_the_general_defaults(capsys, tmp_path, recorded_settings):
    spec = {"type": "gridworld", "rows": 3, "cols": 3, "goal": [[0, 0]], "start": [[2, 2]]}
    env = write_json(tmp_path / "grid.json", spec)
    demos = tmp_path / "demos.csv"
    demos.write_text("state,action\n8,0\n")
    with pytest.raises(StopBeforeSamplingError):
        cli.main([str(arg) for arg in ["infer", "--env", env, "--demos", demos, "--out", tmp_path / "p.nc"]])
    ((problem, settings),) = recorded_settings
    assert float(problem.beta) == 1.0 and "grid_size" not in settings
    assert settings["num_samples"] == registry.KERNELS["gibbs"].default_samples
    assert float(problem.penalty_prior.high) == 0.0 and float(problem.constraint_prior.concentration0) == 9.0
    assert "point-mass defaults" not in capsys.readouterr().err


@pytest.fixture
def recorded_settings(monkeypatch):
    """Replace the sampler by one that records its problem and kernel settings and stops the command."""
    calls = []

    def record(name, problem, run_settings, **settings):
        calls.append((problem, {**settings, "num_samples": run_settings.num_samples}))
        raise StopBeforeSamplingError

    monkeypatch.setattr(registry, "run_sampler", record)
    return calls


def test_the_point_mass_note_names_the_kept_sweeps_only_when_they_are_its_default(capsys, tmp_path, recorded_settings):
    env = write_json(tmp_path / "pointmass.json", {"type": "pointmass"})
    base = ["infer", "--env", env, "--positions", HUMAN_GLOB, "--out", tmp_path / "p.nc"]
    for options, sweeps in (([], POSITIONS_GIBBS_STEPS), (["--steps", "7"], 7)):
        with pytest.raises(StopBeforeSamplingError):
            cli.main([str(arg) for arg in [*base, *options]])
        (note,) = [line for line in capsys.readouterr().err.splitlines() if line.startswith("bicrl: note: recorded")]
        assert recorded_settings.pop()[1]["num_samples"] == sweeps
        assert ("--steps" in note) == (options == []), note
