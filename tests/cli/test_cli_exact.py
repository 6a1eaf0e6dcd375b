"""`bicrl infer` on files written by another program reproduces the exact posterior.

The ENV.json and DEMOS.csv are written here by hand (json and plain text, not bicrl's
writers); the CLI runs in its float32 default; the exact posterior by enumeration is
computed in float64. Tolerance: 4 Monte Carlo standard errors from ArviZ's ESS.
"""

import json

import jax
import numpyro.distributions as dist
import pytest

from bicrl.analysis.exact import exact_posterior
from bicrl.cli import main
from bicrl.io import read_demonstrations, read_environment, read_posterior
from tests.cli.helpers import PAPER_RUN
from tests.samplers.posterior_checks import assert_matches_exact

# A 2 x 3 gridworld, goal top-left, start bottom-right; pairs in (row, col, action) form.
ENVIRONMENT = {
    "type": "gridworld",
    "rows": 2,
    "cols": 3,
    "goal": [[0, 0]],
    "start": [[1, 2]],
    "slip": 0.2,
    "gamma": 0.9,
}
DEMONSTRATIONS = """row,col,action,trajectory
1,2,2,0
1,1,2,0
1,0,0,0
1,2,0,1
0,2,2,1
0,1,2,1
1,2,2,2
1,1,0,2
0,1,2,2
1,2,2,3
1,1,2,3
1,0,0,3
"""
# A tabular 4-state MDP with 2 actions; state 3 terminal; disjoint pairs.
TABULAR = {
    "type": "tabular",
    "transitions": [
        [[0.1, 0.9, 0.0, 0.0], [0.8, 0.0, 0.2, 0.0]],
        [[0.0, 0.1, 0.0, 0.9], [0.5, 0.0, 0.5, 0.0]],
        [[0.0, 0.0, 0.2, 0.8], [0.0, 0.7, 0.3, 0.0]],
        [[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]],
    ],
    "rewards": [-1.0, -1.0, -1.0, 2.0],
    "terminal": [3],
    "start": [0],
    "gamma": 0.85,
}
TABULAR_DEMONSTRATIONS = "state,action\n0,0\n1,1\n0,0\n2,1\n1,0\n0,1\n2,0\n1,1\n"


@pytest.mark.parametrize(
    ("environment", "demonstrations", "penalty_prior"),
    [
        pytest.param(ENVIRONMENT, DEMONSTRATIONS, "Uniform(-20, 0)", id="gridworld"),
        # A tabular ENV.json in the slow run (CI runs it): the same command on the other file format.
        pytest.param(TABULAR, TABULAR_DEMONSTRATIONS, "Uniform(-12, 0)", id="tabular", marks=pytest.mark.slow),
    ],
)
def test_infer_reproduces_the_exact_posterior(tmp_path, environment, demonstrations, penalty_prior):
    env_path, demos_path, out_path = tmp_path / "env.json", tmp_path / "demos.csv", tmp_path / "posterior.nc"
    env_path.write_text(json.dumps(environment))
    demos_path.write_text(demonstrations)
    arguments = ["infer", *PAPER_RUN, "--env", str(env_path), "--demos", str(demos_path), "--out", str(out_path)]
    arguments += ["--steps", "6000", "--warmup", "500", "--chains", "4", "--seed", "3", "--init", "prior"]
    arguments += ["--flip-ratio", "1", "--step-size", "3", "--penalty-prior", penalty_prior]
    assert main(arguments) == 0
    tree = read_posterior(out_path)
    with jax.enable_x64(True):
        env = read_environment(env_path)
        low = float(penalty_prior.split("(")[1].split(",")[0])
        demonstrations = read_demonstrations(demos_path, env)
        # PAPER_RUN's constraint prior, Bernoulli(0.5).
        exact = exact_posterior(
            env.mdp, demonstrations, penalty_prior=dist.Uniform(low, 0.0), constraint_prior=dist.Bernoulli(0.5)
        )
    assert_matches_exact(tree, exact, env.grid_shape)
