"""A bad ENV.json is refused before JAX is imported: the error comes at once, not after a second of imports."""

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
    code = (
        "import sys\n"
        "from bicrl import cli\n"
        f"status = cli.main(['infer', '--env', {str(env)!r}, '--demos', {str(demos)!r}, '--out', "
        f"{str(tmp_path / 'out.nc')!r}])\n"
        "print('jax' in sys.modules, 'numpyro' in sys.modules, status)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.split() == ["False", "False", "2"], result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith(f"bicrl: error: {env}: ") and fragment in line, line
    assert not (tmp_path / "out.nc").exists()
