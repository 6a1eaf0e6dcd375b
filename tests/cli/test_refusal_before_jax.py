"""A bad ENV.json or DEMOS.csv is refused before JAX is imported: the error comes at once, not after a second.

DEMOS.csv is checked against what ENV.json's spec gives without building the environment: a
gridworld's every bound; a tabular MDP's ids (sizes in its transition file) once it is built.
"""

import json
import subprocess
import sys

import pytest

BAD_ENVIRONMENTS = [
    ({"type": "gridworld", "rows": 3}, "cols: missing required key for type 'gridworld'"),
    ({"type": "maze"}, "type: unknown environment type 'maze'"),
    ({"type": "gridworld", "rows": 3, "cols": 3, "goal": [[0, 0]], "start": [[2, 2]], "slip": 2}, "slip: must lie"),
    ({"type": "pointmass", "n_grid": 1}, "n_grid: "),
]


@pytest.mark.parametrize(("spec", "fragment"), BAD_ENVIRONMENTS)
def test_infer_refuses_a_bad_environment_without_importing_jax(tmp_path, spec, fragment):
    env = tmp_path / "env.json"
    env.write_text(json.dumps(spec))
    demos = tmp_path / "demos.csv"
    demos.write_text("state,action\n0,0\n")
    assert _refused_without_jax(["infer", "--env", env, "--demos", demos, "--out", tmp_path / "out.nc"], env, fragment)
    assert not (tmp_path / "out.nc").exists()


@pytest.mark.parametrize(
    "command",
    [
        ["simulate", "--trajectories", "2", "--beta", "1", "--seed", "0", "--out", "{folder}/pairs.csv"],
        ["active", "--demos", "{folder}/demos.csv", "--queries", "1", "--per-query", "1", "--out", "{folder}/run"],
        ["compare", "--demos", "{folder}/demos.csv"],
    ],
    ids=lambda command: command[0],
)
def test_the_other_commands_refuse_a_bad_environment_without_importing_jax(tmp_path, command):
    spec, fragment = BAD_ENVIRONMENTS[0]
    env = tmp_path / "env.json"
    env.write_text(json.dumps(spec))
    (tmp_path / "demos.csv").write_text("state,action\n0,0\n")
    argv = [command[0], "--env", env, *(str(arg).format(folder=tmp_path) for arg in command[1:])]
    assert _refused_without_jax(argv, env, fragment)
    assert sorted(path.name for path in tmp_path.iterdir()) == ["demos.csv", "env.json"]


def _refused_without_jax(argv, env, fragment) -> bool:
    """Run ``bicrl argv`` in a fresh process: status 2, one error line naming ``env``, and neither JAX nor NumPyro."""
    code = (
        "import sys\n"
        "from bicrl import cli\n"
        f"status = cli.main({[str(arg) for arg in argv]!r})\n"
        "print('jax' in sys.modules, 'numpyro' in sys.modules, status)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.split() == ["False", "False", "2"], result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith(f"bicrl: error: {env}: ") and fragment in line, line
    return True


GRID = {"type": "gridworld", "rows": 3, "cols": 3, "goal": [[0, 0]], "start": [[2, 2]]}
BAD_DEMONSTRATIONS = [
    ("state,action\n0,9\n", "line 2: action 9 out of range [0, 4)"),
    ("state,action\n9,0\n", "line 2: state 9 out of range [0, 9)"),
    ("row,col,action\n3,0,1\n", "line 2: row 3 out of range [0, 3)"),
    ("state,action\n0,up\n", "line 2: action"),
    ("state,action\n", "line 2: no state-action pairs"),
    ("sate,action\n0,0\n", "line 1: header must be"),
    ("state,action,demonstrator\n0,0,\n", "line 2: demonstrator is empty"),
]


@pytest.mark.parametrize(("text", "fragment"), BAD_DEMONSTRATIONS)
def test_infer_refuses_a_bad_demonstrations_file_without_importing_jax(tmp_path, text, fragment):
    env = tmp_path / "env.json"
    env.write_text(json.dumps(GRID))
    demos = tmp_path / "demos.csv"
    demos.write_text(text)
    argv = ["infer", "--env", env, "--demos", demos, "--out", tmp_path / "out.nc"]
    assert _refused_without_jax(argv, demos, fragment)
    assert sorted(path.name for path in tmp_path.iterdir()) == ["demos.csv", "env.json"]


def test_a_tabular_environment_refuses_row_col_columns_before_jax_and_its_ids_once_built(tmp_path):
    import numpy as np

    from bicrl.io.demonstrations import check_demonstrations_file

    demos = tmp_path / "demos.csv"
    demos.write_text("row,col,action\n0,0,0\n")
    with pytest.raises(ValueError, match="row,col columns need a gridworld"):
        check_demonstrations_file(demos, {"type": "tabular"})
    # Its sizes are in its transition file: an id is checked against them once the environment is built.
    demos.write_text("state,action\n500,0\n")
    check_demonstrations_file(demos, {"type": "tabular"})
    np.save(tmp_path / "transitions.npy", np.full((2, 1, 2), 0.5))
    from bicrl.io import environment_from_spec, read_demonstrations

    spec = {
        "type": "tabular",
        "transitions": "transitions.npy",
        "rewards": [0, 0],
        "terminal": [],
        "start": [0],
        "gamma": 0.9,
    }
    environment = environment_from_spec(spec, folder=tmp_path)
    with pytest.raises(ValueError, match=r"line 2: state 500 out of range \[0, 2\)"):
        read_demonstrations(demos, environment)


@pytest.mark.parametrize(
    "command",
    [
        ["active", "--queries", "1", "--per-query", "1", "--out", "{folder}/run"],
        ["compare"],
    ],
    ids=lambda command: command[0],
)
def test_active_and_compare_refuse_a_bad_demonstrations_file_without_importing_jax(tmp_path, command):
    env = tmp_path / "env.json"
    env.write_text(json.dumps({**GRID, "true_constraints": [[1, 1]], "true_penalty": -5}))
    demos = tmp_path / "demos.csv"
    demos.write_text("state,action\n0,9\n")
    argv = [command[0], "--env", env, "--demos", demos, *(str(arg).format(folder=tmp_path) for arg in command[1:])]
    assert _refused_without_jax(argv, demos, "line 2: action 9 out of range [0, 4)")
    assert sorted(path.name for path in tmp_path.iterdir()) == ["demos.csv", "env.json"]
