"""``bicrl summarize`` on a large grid: a compact view (counts, shaded map, top states) instead of every number."""

from __future__ import annotations

import numpy as np

from bicrl.analysis.convert import environment_state_coords, samples_to_datatree
from bicrl.analysis.model_groups import constant_data_group
from bicrl.cli.report import format_compact, format_grid, is_large
from bicrl.io import write_posterior
from bicrl.model import pointmass
from tests.cli.helpers import run


def test_the_compact_view_counts_shades_and_lists_the_most_probable_states():
    values = np.zeros((3, 4))
    values[0, 1], values[1, 2], values[2, 3], values[2, 0] = 0.97, 0.6, 0.1, 0.3
    truth = np.zeros(12, dtype=bool)
    truth[1] = True
    lines = format_compact(values.reshape(-1), (3, 4), truth=truth).splitlines()
    assert lines == [
        "  2 of 12 states have P >= 0.5; 3 are uncertain (0.05 <= P <= 0.95)",
        "  shades: '.' < 0.05 <= ':' < 0.25 <= '+' < 0.5 <= '*' < 0.75 <= '#' < 0.95 <= '@'; "
        "rows top to bottom, columns left to right",
        "  0 . @ . .",
        "  1 . . * .",
        "  2 + . . :",
        "  The 4 most probable:",
        "    (row 0, col 1)  0.97  (a true constraint)",
        "    (row 1, col 2)  0.60",
        "    (row 2, col 0)  0.30",
        "    (row 2, col 3)  0.10",
    ]
    positions = (np.arange(12) / 10, np.arange(12)[::-1] / 10)
    assert format_compact(values.reshape(-1), (3, 4), positions=positions, top=1).splitlines()[-2:] == [
        "  The 1 most probable (of 4 with P >= 0.05):",
        "    (row 0, col 1) x 0.10 y 1.00  0.97",
    ]
    # No grid: no shaded map; nothing likely: said so.
    assert format_compact(np.zeros(500), None).splitlines() == [
        "  0 of 500 states have P >= 0.5; 0 are uncertain (0.05 <= P <= 0.95)",
        "  No state has P >= 0.05.",
    ]


def test_only_grids_wider_than_20_columns_or_above_400_states_are_compact():
    assert not is_large((8, 10), 80) and not is_large((20, 20), 400) and not is_large(None, 400)
    assert is_large((3, 21), 63) and is_large((21, 20), 420) and is_large(None, 401)
    assert format_grid([0.0, 0.5, 1.0, 0.125], (2, 2)).splitlines() == ["  0.00 0.50", "  1.00 0.12"]


def test_summarize_prints_a_large_point_mass_posterior_compactly(capsys, tmp_path):
    environment = pointmass(n_grid=22, speeds=(0.05, 0.1), constraint_center=(0.5, 0.5), constraint_radius=0.15)
    n_states = environment.mdp.n_states
    rng = np.random.default_rng(0)
    probability = np.where(environment.true_constraints, 0.9, 0.01)
    samples = {
        "constraints": (rng.random((2, 30, n_states)) < probability).astype(np.int32),
        "penalty": rng.uniform(-15.0, -5.0, (2, 30)).astype(np.float32),
    }
    tree = samples_to_datatree(
        samples,
        {"lp": rng.normal(size=(2, 30))},
        grid_shape=environment.grid_shape,
        attrs={"sampler": "gridwalk", "seed": 0},
        state_coords=environment_state_coords(environment),
    )
    tree["constant_data"] = constant_data_group(environment)
    posterior = tmp_path / "large.nc"
    write_posterior(posterior, tree)

    status, out, err = run(capsys, "summarize", posterior)
    assert status == 0, err
    heading = "Posterior mean P(constraint | D) (22 x 22), compact (more than 20 columns or 400 states):"
    assert heading in out
    compact = out.split(heading + "\n")[1].split("\n\n")[0].splitlines()
    assert compact[0].endswith("of 484 states have P >= 0.5; " + compact[0].split("; ")[1])
    shaded = compact[2:24]
    assert [line.split()[0] for line in shaded] == [str(row) for row in range(22)]
    assert all(len(line.split()) == 23 for line in shaded)  # the row number, then one character a cell
    assert compact[24].startswith("  The 10 most probable (of ")
    listed = compact[25:35]
    assert all(" x 0." in line and " y 0." in line and line.endswith("(a true constraint)") for line in listed)
    assert "0.01 0.01" not in out  # not the wall of numbers
    assert "Metrics against" in out and "Convergence:" in out
