"""What the tests of the ``bicrl`` command line share: a small problem and how to run and judge a command."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from bicrl import cli

ENV_SPEC = {
    "type": "gridworld",
    "rows": 3,
    "cols": 3,
    "goal": [[0, 0]],
    "start": [[2, 2]],
    "slip": 0.1,
    "true_constraints": [[1, 1]],
    "true_penalty": -10.0,
}
"""A 3 x 3 gridworld with one constraint in the middle: small enough for short runs."""

DEMOS_TEXT = "row,col,action\n2,2,0\n1,2,0\n0,2,2\n0,1,2\n"
"""Four pairs on :data:`ENV_SPEC`'s grid, in DEMOS.csv format."""


def write_problem(folder: Path) -> dict:
    """Write ``env.json`` (:data:`ENV_SPEC`) and ``demos.csv`` (:data:`DEMOS_TEXT`) into ``folder``; their paths."""
    env = folder / "env.json"
    env.write_text(json.dumps(ENV_SPEC))
    demos = folder / "demos.csv"
    demos.write_text(DEMOS_TEXT)
    return {"env": env, "demos": demos, "folder": folder}


def run(capsys, *argv):
    """``main(argv)`` in this process -> (status, stdout, stderr)."""
    status = cli.main([str(arg) for arg in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def run_in_a_fresh_process(*argv):
    """``main(argv)`` in a new interpreter -> (whether it imported JAX, status, stderr)."""
    code = (
        "import sys\nfrom bicrl import cli\n"
        f"status = cli.main({[str(arg) for arg in argv]!r})\n"
        "print('jax' in sys.modules, status)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    imported, status = result.stdout.split()
    return imported == "True", int(status), result.stderr


def assert_one_line_error(status, err, fragment):
    """A usage error: status 2 and one ``bicrl: error:`` line containing ``fragment``, no traceback."""
    assert status == 2
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("bicrl: error: ")
    assert fragment in lines[0], lines[0]
    assert "Traceback" not in err


def without_warnings(err):
    """``err`` less its ``bicrl: warning:`` lines (a too-short run's convergence verdict, when that is not
    what a test is about)."""
    return "\n".join(line for line in err.splitlines() if not line.startswith("bicrl: warning:"))


PAPER_RUN = ("--sampler", "gridwalk", "--chains", "1", "--constraint-prior", "Bernoulli(0.5)")
"""``bicrl infer`` options of the paper's run (one Grid-Walk chain, Bernoulli(0.5) bits): the quick run most
command-line tests need. The defaults (4 chains of ``gibbs``) are tested in test_cli_defaults.py."""
