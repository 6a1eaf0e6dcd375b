"""``bicrl plot``: the figures of a posterior file, written as one set, refusing bad input in one line."""

from __future__ import annotations

import errno
import json
import os
import shutil

import numpy as np
import pytest

from bicrl import cli
from bicrl.analysis import figures
from bicrl.cli.plot import OUTPUT_FILES
from bicrl.io import read_posterior, write_posterior
from tests.cli.helpers import PAPER_RUN, assert_one_line_error, run, write_problem
from tests.cli.test_cli_positions import HUMAN_GLOB, POINTMASS_SPEC

STEPS = "40"
PNG = b"\x89PNG"


@pytest.fixture(scope="module")
def grid_posterior(tmp_path_factory):
    """``bicrl infer`` on the 3 x 3 problem of the command-line tests, once for the module."""
    problem = write_problem(tmp_path_factory.mktemp("grid"))
    out = problem["folder"] / "posterior.nc"
    argv = ["infer", *PAPER_RUN, "--env", problem["env"], "--demos", problem["demos"], "--out", out, "--steps", STEPS]
    assert cli.main([str(arg) for arg in argv]) == 0
    return out


@pytest.fixture(scope="module")
def point_mass_posterior(tmp_path_factory):
    """``bicrl infer --positions`` on the recorded human trajectories (12 x 12 point mass), once for the module."""
    folder = tmp_path_factory.mktemp("pointmass")
    env = folder / "pointmass.json"
    env.write_text(json.dumps(POINTMASS_SPEC))
    out = folder / "posterior.nc"
    argv = ["infer", *PAPER_RUN, "--env", env, "--positions", HUMAN_GLOB, "--out", out, "--steps", STEPS, "--beta", 10]
    assert cli.main([str(arg) for arg in argv]) == 0
    return out


def _check_written(folder, text):
    assert sorted(os.listdir(folder)) == sorted(OUTPUT_FILES)  # no lock file, no temporaries left behind
    for name in OUTPUT_FILES:
        assert (folder / name).read_bytes().startswith(PNG)
    assert f"Wrote {', '.join(str(folder / name) for name in OUTPUT_FILES)}" in text


def test_plot_writes_the_figures_of_a_gridworld_posterior(grid_posterior, capsys, tmp_path):
    out = tmp_path / "figures"
    status, text, err = run(capsys, "plot", grid_posterior, "--out", out, "--dpi", 60)
    assert status == 0, err
    _check_written(out, text)
    assert text.splitlines()[0].startswith("NOT converged: one chain cannot show")  # the verdict stored in the file


def test_plot_writes_the_figures_of_a_point_mass_posterior_on_x_and_y(point_mass_posterior, capsys, tmp_path):
    status, text, err = run(capsys, "plot", point_mass_posterior, "--out", tmp_path / "figures", "--dpi", 60)
    assert status == 0, err
    _check_written(tmp_path / "figures", text)
    figure = figures.constraint_map_figure(read_posterior(point_mass_posterior))
    ax = figure.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x", "y")
    legend = [text.get_text() for text in figure.legends[0].get_texts()]
    assert "demonstrations (19 trajectories)" in legend
    assert "true constraint" not in legend  # no obstacle was given (issue 20)


def test_the_default_folder_is_beside_the_posterior(grid_posterior, capsys, tmp_path):
    posterior = tmp_path / "run.nc"
    shutil.copy(grid_posterior, posterior)
    status, text, err = run(capsys, "plot", posterior, "--overlay", "none", "--dpi", 40)
    assert status == 0, err
    _check_written(tmp_path / "run-figures", text)


def test_plot_without_a_truth_or_predictions(grid_posterior, capsys, tmp_path):
    tree = read_posterior(grid_posterior)
    tree["constant_data"] = tree["constant_data"].to_dataset().drop_vars(["true_constraints", "true_penalty"])
    no_truth = tmp_path / "no_truth.nc"
    write_posterior(no_truth, tree)
    status, text, err = run(capsys, "plot", no_truth, "--out", tmp_path / "a", "--dpi", 40)
    assert status == 0, err
    _check_written(tmp_path / "a", text)

    bare = tmp_path / "bare.nc"
    write_posterior(bare, tree.drop_nodes(["posterior_predictive", "observed_data"]))
    status, text, err = run(capsys, "plot", bare, "--out", tmp_path / "b", "--dpi", 40)
    assert status == 0, err
    _check_written(tmp_path / "b", text)
    assert err == f"bicrl: note: {bare} has no posterior_predictive group: ppc.png says so\n"


def test_bad_input_is_refused_in_one_line_naming_the_file(grid_posterior, capsys, tmp_path):
    absent = tmp_path / "absent.nc"
    status, _, err = run(capsys, "plot", absent, "--out", tmp_path / "out")
    assert_one_line_error(status, err, f"{absent}: no such file")
    text = tmp_path / "text.nc"
    text.write_text("not a netCDF file\n")
    status, _, err = run(capsys, "plot", text, "--out", tmp_path / "out")
    assert_one_line_error(status, err, f"{text}: not a readable netCDF posterior")

    tree = read_posterior(grid_posterior)
    observed = tree["observed_data"].to_dataset()
    state = observed["state"].values.copy()
    state[0] = 9
    tree["observed_data"] = observed.assign(state=("pair", state))
    broken = tmp_path / "broken.nc"
    write_posterior(broken, tree)
    status, _, err = run(capsys, "plot", broken, "--out", tmp_path / "out")
    assert_one_line_error(status, err, f"{broken}: observed_data/state: holds 9, outside the 9 states [0, 9)")
    assert not (tmp_path / "out").exists()  # bad input leaves no folder behind


def test_bad_output_folders_and_options_are_refused(grid_posterior, capsys, tmp_path):
    status, _, err = run(capsys, "plot", grid_posterior, "--out", grid_posterior)
    assert_one_line_error(status, err, f"--out: {grid_posterior} exists and is not a directory")
    status, _, err = run(capsys, "plot", grid_posterior, "--out", tmp_path / "missing" / "figures")
    assert_one_line_error(status, err, f"--out: folder {tmp_path / 'missing'} does not exist")
    status, _, err = run(capsys, "plot", grid_posterior, "--out", tmp_path, "--overlay", "lines")
    assert_one_line_error(status, err, "--overlay: invalid choice: 'lines'")
    status, _, err = run(capsys, "plot", grid_posterior, "--out", tmp_path, "--dpi", 0)
    assert_one_line_error(status, err, "--dpi: must be an integer in [30, 600]")


def test_an_output_that_is_the_input_is_refused(grid_posterior, capsys, tmp_path):
    # A posterior file that happens to be named like a figure in the output folder.
    posterior = tmp_path / "penalty.png"
    shutil.copy(grid_posterior, posterior)
    before = posterior.read_bytes()
    status, _, err = run(capsys, "plot", posterior, "--out", tmp_path)
    assert_one_line_error(status, err, "is the same file as the input POSTERIOR.nc")
    assert posterior.read_bytes() == before
    os.link(posterior, tmp_path / "linked.nc")
    status, _, err = run(capsys, "plot", tmp_path / "linked.nc", "--out", tmp_path)
    assert_one_line_error(status, err, "is the same file as the input POSTERIOR.nc")


def test_the_figures_are_replaced_all_or_none(grid_posterior, capsys, tmp_path, monkeypatch):
    out = tmp_path / "figures"
    out.mkdir()
    for name in OUTPUT_FILES:
        (out / name).write_bytes(b"old " + name.encode())

    class FullDisk:
        def savefig(self, path, **kwargs):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setitem(figures.FIGURES, "ppc.png", lambda tree: FullDisk())
    status, _, err = run(capsys, "plot", grid_posterior, "--out", out, "--dpi", 40)
    assert status == 2
    assert err == f"bicrl: error: {out / 'ppc.png'}: No space left on device\n"  # the output, not a temporary
    assert sorted(os.listdir(out)) == sorted(OUTPUT_FILES)
    for name in OUTPUT_FILES:
        assert (out / name).read_bytes() == b"old " + name.encode()

    monkeypatch.undo()
    status, text, err = run(capsys, "plot", grid_posterior, "--out", out, "--dpi", 40)
    assert status == 0, err
    _check_written(out, text)


def test_plot_help_names_the_files_and_the_overlays(capsys):
    status, out, _ = run(capsys, "plot", "--help")
    assert status == 0
    text = " ".join(out.split())
    assert "constraint_map.png, penalty.png and ppc.png" in text
    assert "{auto,trajectories,visits,none}" in text
    assert "default: POSTERIOR-figures beside POSTERIOR.nc" in text
    assert np.all([name in figures.FIGURES for name in OUTPUT_FILES])
