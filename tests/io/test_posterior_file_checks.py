"""``bicrl summarize`` validates POSTERIOR.nc as strictly as ENV.json: one named line, never a traceback.

Each damaged file is a valid posterior (built from arrays, no sampling) with one thing
changed; the old reader printed a traceback for the layout cases and summarised a bit of
7 as "P(constraint) = 7.00". Also: a reader that goes away (``summarize | head``) ends the
command quietly.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from bicrl.analysis.convert import samples_to_datatree
from bicrl.io import posterior_attributes, read_posterior
from tests.cli.helpers import ENV_SPEC, assert_one_line_error, run

CHAINS, DRAWS, ROWS, COLS = 2, 5, 3, 3


def valid_tree(**drop):
    rng = np.random.default_rng(3)
    samples = {
        "constraints": rng.integers(0, 2, (CHAINS, DRAWS, ROWS * COLS)).astype(np.int32),
        "penalty": rng.uniform(-30, 0, (CHAINS, DRAWS)).astype(np.float32),
    }
    stats = {"lp": -rng.uniform(1, 5, (CHAINS, DRAWS)), "acceptance_rate": rng.uniform(0, 1, (CHAINS, DRAWS))}
    best = {
        "lp": -np.ones(CHAINS),
        "constraints": samples["constraints"][:, 0],
        "penalty": samples["penalty"][:, 0],
    }
    attrs = posterior_attributes(sampler="gridwalk", settings={}, seed=0, grid_shape=(ROWS, COLS), n_states=ROWS * COLS)
    return samples_to_datatree(
        samples,
        None if "sample_stats" in drop else stats,
        None if "map_estimate" in drop else best,
        grid_shape=(ROWS, COLS),
        attrs=attrs,
    )


def _replace_posterior(tree, change):
    tree["posterior"] = change(tree["posterior"].to_dataset())
    return tree


def _set(name, values):
    def change(dataset):
        return dataset.assign({name: (dataset[name].dims, values)})

    return change


def _damaged():
    shape = (CHAINS, DRAWS, ROWS, COLS)
    seven = np.zeros(shape, np.int32)
    seven[0, 1, 1, 1] = 7
    return {
        "no chain dim": (
            lambda: _replace_posterior(valid_tree(), lambda d: d.rename({"chain": "run"})),
            "posterior/constraints: dims ('run', 'draw', 'row', 'col')",
        ),
        "zero draws": (
            lambda: _replace_posterior(valid_tree(sample_stats=True), lambda d: d.isel(draw=slice(0, 0))),
            "posterior/draw: has 0 entries",
        ),
        "string constraints": (
            lambda: _replace_posterior(valid_tree(), _set("constraints", np.full(shape, "on"))),
            "posterior/constraints: dtype <U2, expected integer 0/1 bits",
        ),
        "a bit of 7": (
            lambda: _replace_posterior(valid_tree(), _set("constraints", seven)),
            "posterior/constraints: holds 7: every bit must be 0 or 1",
        ),
        "float bits": (
            lambda: _replace_posterior(valid_tree(), _set("constraints", np.full(shape, 0.5))),
            "posterior/constraints: dtype float64",
        ),
        "NaN penalty": (
            lambda: _replace_posterior(valid_tree(), _set("penalty", np.full((CHAINS, DRAWS), np.nan))),
            "posterior/penalty: holds NaN or inf",
        ),
        "positive penalty": (
            lambda: _replace_posterior(valid_tree(), _set("penalty", np.full((CHAINS, DRAWS), 50.0))),
            "posterior/penalty: holds 50.0, above 0.0",
        ),
        "no lp anywhere": (
            lambda: valid_tree(sample_stats=True, map_estimate=True),
            "sample_stats/lp: missing, and there is no map_estimate group",
        ),
        "a bad grid attribute": (
            lambda: _with_attrs(valid_tree(), grid_rows="three"),
            "attribute grid_rows: must be an integer >= 1, got 'three'",
        ),
        "a grid attribute that disagrees": (
            lambda: _with_attrs(valid_tree(), n_states=10),
            "attribute n_states: is 10, but the constraints have 9",
        ),
    }


def _with_attrs(tree, **attrs):
    tree.attrs.update(attrs)
    return tree


DAMAGED = _damaged()


@pytest.fixture
def env(tmp_path):
    path = tmp_path / "env.json"
    path.write_text(json.dumps(ENV_SPEC))
    return path


@pytest.mark.parametrize("case", sorted(DAMAGED))
def test_summarize_refuses_a_damaged_posterior_in_one_named_line(tmp_path, env, capsys, case):
    build, fragment = DAMAGED[case]
    path = tmp_path / "posterior.nc"
    build().to_netcdf(path)
    status, out, err = run(capsys, "summarize", path, "--env", env)
    assert_one_line_error(status, err, f"{path}: {fragment}")
    assert "P(constraint" not in out


def test_summarize_of_the_undamaged_posterior_works(tmp_path, env, capsys):
    """The control of the cases above, with and without the optional groups."""
    for name, tree in {"full": valid_tree(), "no map": valid_tree(map_estimate=True)}.items():
        path = tmp_path / f"{name}.nc"
        tree.to_netcdf(path)
        status, out, err = run(capsys, "summarize", path, "--env", env)
        assert status == 0, err
        assert "Metrics against 1 true constraints" in out


def test_a_netcdf_declaring_a_huge_variable_is_refused_before_loading(tmp_path, capsys):
    netcdf = pytest.importorskip("netCDF4")
    path = tmp_path / "huge.nc"
    with netcdf.Dataset(path, "w") as dataset:
        group = dataset.createGroup("posterior")
        for name, size in (("chain", 4), ("draw", 10**6), ("state", 10**8)):
            group.createDimension(name, size)
        # 1.6 PB declared; HDF5 allocates chunks only when written, so the file stays a few KB.
        group.createVariable("constraints", "i4", ("chain", "draw", "state"), chunksizes=(1, 1, 1000))
        group.createVariable("penalty", "f4", ("chain", "draw"))
    assert path.stat().st_size < 100_000
    status, _, err = run(capsys, "summarize", path)
    assert_one_line_error(status, err, f"{path}: posterior/constraints (of 1600000016000000 bytes in all): ")
    assert "GiB declared, more than this machine's" in err


def test_summarize_refuses_a_posterior_that_is_not_a_regular_file(tmp_path, capsys):
    (tmp_path / "folder.nc").mkdir()
    status, _, err = run(capsys, "summarize", tmp_path / "folder.nc")
    assert_one_line_error(status, err, "folder.nc: is not a regular file (it is a directory)")


def test_read_posterior_closes_the_file_so_a_rewrite_is_read_afresh(tmp_path):
    path = tmp_path / "posterior.nc"
    valid_tree().to_netcdf(path)
    first = read_posterior(path)
    tree = valid_tree()
    tree["posterior"]["penalty"].values[:] = -1.0
    tree.to_netcdf(path)  # would fail, or be read stale, while a cached handle held the old file
    assert np.all(read_posterior(path)["posterior"]["penalty"].values == -1.0)
    assert not np.all(first["posterior"]["penalty"].values == -1.0)


def test_summarize_into_a_closed_pipe_exits_quietly(tmp_path):
    path = tmp_path / "posterior.nc"
    valid_tree().to_netcdf(path)
    process = subprocess.Popen(
        [sys.executable, "-m", "bicrl.cli", "summarize", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    process.stdout.close()  # `| head -0`: the reader is gone before the first line is written
    with process.stderr:
        err = process.stderr.read()
    assert process.wait(timeout=120) == 141, err
    assert err == ""


def test_boolean_and_nan_sample_stats_are_read_back(tmp_path):
    # NumPyro's diverging flags are booleans; a per-move-type rate is NaN at a draw without that move.
    tree = valid_tree()
    diverging = np.zeros((CHAINS, DRAWS), bool)
    diverging[1, 2] = True
    flip_rate = np.where(np.arange(DRAWS) % 2 == 0, 1.0, np.nan) * np.ones((CHAINS, 1))
    tree["sample_stats"] = (
        tree["sample_stats"]
        .to_dataset()
        .assign(diverging=(("chain", "draw"), diverging), flip_rate=(("chain", "draw"), flip_rate))
    )
    path = tmp_path / "posterior.nc"
    tree.to_netcdf(path)
    stats = read_posterior(path)["sample_stats"]
    assert stats["diverging"].dtype == bool and int(stats["diverging"].sum()) == 1
    np.testing.assert_array_equal(stats["flip_rate"].values, flip_rate)
