"""A bad ENV.json is refused before JAX is imported: the error comes at once, not after a second of imports.

A bad DEMOS.csv is not (yet): the pairs are checked against the built environment, and building
it imports JAX.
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
