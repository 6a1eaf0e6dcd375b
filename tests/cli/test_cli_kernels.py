"""`bicrl infer --sampler NAME` for every kernel, its kernel options, and `bicrl compare`.

The slow tests write a tiny ENV.json and DEMOS.csv by hand (json and plain text, not
bicrl's writers), run the CLI in its float32 default and compare the posterior with the
exact one (enumeration in float64), within 4 Monte Carlo standard errors.
"""

import csv
import json

import jax
import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl import cli
from bicrl.analysis.exact import exact_posterior
from bicrl.cli.options import KERNEL_OPTIONS
from bicrl.io import read_demonstrations, read_environment, read_posterior
from bicrl.samplers import registry
from bicrl.samplers.registry import KERNEL_NAMES, KERNELS
from tests.cli.helpers import PAPER_RUN
from tests.samplers.test_kernels_exact import assert_close_to_exact

# A 2 x 3 gridworld, goal top-right, start bottom-left; pairs in (row, col, action) form.
ENVIRONMENT = {
    "type": "gridworld",
    "rows": 2,
    "cols": 3,
    "goal": [[0, 2]],
    "start": [[1, 0]],
    "slip": 0.2,
    "gamma": 0.9,
}
DEMONSTRATIONS = """trajectory,row,col,action
0,1,0,3
0,1,1,3
0,1,2,0
1,1,0,0
1,0,0,3
1,0,1,3
2,1,0,3
2,1,1,0
2,0,1,3
3,1,0,3
3,1,1,3
3,1,2,0
"""
PENALTY_PRIOR = "Uniform(-20, 0)"


@pytest.fixture
def problem(tmp_path):
    env_path, demos_path = tmp_path / "env.json", tmp_path / "demos.csv"
    env_path.write_text(json.dumps(ENVIRONMENT))
    demos_path.write_text(DEMONSTRATIONS)
    return env_path, demos_path


def _run(capsys, *arguments):
    status = cli.main([str(argument) for argument in arguments])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@pytest.fixture
def no_sampling(monkeypatch):
    """Fail the test if a command gets as far as sampling (validation must come first)."""

    def refuse(*args, **kwargs):
        raise AssertionError("sampling started although the input was bad")

    monkeypatch.setattr(registry, "run_sampler", refuse)


def test_the_cli_offers_every_registered_kernel():
    infer = cli.build_parser()._subparsers._group_actions[0].choices["infer"]
    (sampler,) = [action for action in infer._actions if action.dest == "sampler"]
    assert tuple(sampler.choices) == KERNEL_NAMES
    # Every kernel option of the CLI is a setting of some kernel (else it could never apply).
    for key in KERNEL_OPTIONS:
        assert any(key in spec.defaults for spec in KERNELS.values()), key


BAD_KERNEL_OPTIONS = [
    (["--sampler", "gridwalk", "--modified"], "--modified: applies to --sampler dhmcgibbs only, not gridwalk"),
    (["--sampler", "mixedhmc", "--modified"], "--modified: applies to --sampler dhmcgibbs only, not mixedhmc"),
    (["--sampler", "informed", "--temperatures", "1,0.5,0"], "--temperatures: applies to --sampler tempered only"),
    (["--sampler", "dhmcgibbs", "--flip-ratio", "3"], "--flip-ratio: applies to --sampler gridwalk or informed"),
    (["--sampler", "mixedhmc", "--step-size", "2"], "--step-size: applies to --sampler gridwalk or informed"),
    (["--sampler", "tempered", "--temperatures", "1,0.7,0.8"], "--temperatures: must be strictly decreasing"),
    (["--sampler", "tempered", "--temperatures", "0.9,0"], "--temperatures: must start at 1"),
    (["--sampler", "tempered", "--temperatures", "1,x"], "--temperatures: must be comma-separated numbers"),
    (["--sampler", "nuts"], "--sampler: invalid choice"),
    (["--sampler", "informed", "--flip-scale", "0.5"], "--flip-scale: applies to --sampler multiflip only"),
    (["--sampler", "multiflip", "--flip-scale", "1.5"], "--flip-scale: must lie in (0, 1]"),
]


@pytest.mark.parametrize(("options", "message"), BAD_KERNEL_OPTIONS)
def test_bad_kernel_options_are_usage_errors(capsys, problem, tmp_path, no_sampling, options, message):
    env_path, demos_path = problem
    out = tmp_path / "posterior.nc"
    status, _, err = _run(capsys, "infer", *PAPER_RUN, "--env", env_path, "--demos", demos_path, "--out", out, *options)
    assert status == 2
    assert err.startswith(f"bicrl: error: {message}") and err.count("\n") == 1, err
    assert not out.exists()


BAD_COMPARE = [
    (["--samplers", "gridwalk,nuts"], "--samplers: must be distinct names"),
    (["--samplers", "gridwalk,gridwalk"], "--samplers: must be distinct names"),
    (["--steps", "5"], "--steps: must be an integer >= 10"),
    (["--chains", "1"], "--chains: must be an integer >= 2"),
    (["--out", "TABLE.csv"], "--out: name the Markdown table"),
    (["--penalty-prior", "Normal(0, 1)"], "--penalty-prior: "),
]


@pytest.mark.parametrize(("options", "message"), BAD_COMPARE)
def test_bad_compare_options_are_usage_errors(capsys, problem, tmp_path, monkeypatch, options, message):
    import bicrl.compare

    monkeypatch.setattr(bicrl.compare, "compare_kernels", lambda *a, **k: pytest.fail("compare ran on bad input"))
    monkeypatch.chdir(tmp_path)
    env_path, demos_path = problem
    status, _, err = _run(capsys, "compare", "--env", env_path, "--demos", demos_path, *options)
    assert status == 2
    assert err.startswith(f"bicrl: error: {message}") and err.count("\n") == 1, err


def test_compare_refuses_a_missing_file(capsys, problem, tmp_path):
    env_path, _ = problem
    status, _, err = _run(capsys, "compare", "--env", env_path, "--demos", tmp_path / "absent.csv")
    assert status == 2 and "absent.csv" in err


@pytest.mark.parametrize(
    ("options", "recorded"),
    [
        # In the slow run (CI runs both): each case compiles its kernel's program afresh, and the default
        # kernel's recorded settings are checked by test_cli_defaults.py.
        pytest.param(
            ["--sampler", "informed"],
            {"sampler": "informed", "flip_ratio": 4.0, "step_size": 1.0, "warmup": 0},
            id="informed",
            marks=pytest.mark.slow,
        ),
        pytest.param(
            ["--sampler", "tempered", "--temperatures", "1,0.5,0", "--flip-ratio", "2"],
            {"sampler": "tempered", "temperatures": "1,0.5,0", "flip_ratio": 2.0, "chains": 2},
            id="tempered",
            marks=pytest.mark.slow,
        ),
    ],
)
def test_infer_records_the_kernel_and_its_settings(capsys, problem, tmp_path, options, recorded):
    env_path, demos_path = problem
    out = tmp_path / "posterior.nc"
    status, stdout, err = _run(
        capsys, "infer", *PAPER_RUN, "--env", env_path, "--demos", demos_path, "--out", out,
        "--steps", "30", "--chains", "2", *options,
    )  # fmt: skip
    assert status == 0, err
    tree = read_posterior(out)
    for key, value in recorded.items():
        assert tree.attrs[key] == value, key
    assert tree["posterior"]["constraints"].shape == (2, 30, 2, 3)
    assert np.all(np.isfinite(tree["sample_stats"]["lp"].values))
    assert tree["map_estimate"]["lp"].shape == (2,)
    assert recorded["sampler"] in stdout


@pytest.mark.slow
def test_compare_writes_the_table_and_the_csv(capsys, problem, tmp_path):
    env_path, demos_path = problem
    table = tmp_path / "table.md"
    status, stdout, err = _run(
        capsys, "compare", "--env", env_path, "--demos", demos_path, "--out", table, "--samplers", "gridwalk,tempered",
        "--steps", "40", "--chains", "2", "--seed", "1",
    )  # fmt: skip
    assert status == 0, err
    lines = table.read_text().splitlines()
    assert lines[0].startswith("| sampler | draws x chains | wall s | ESS bulk r_p")
    assert [line.split("|")[1].split()[0] for line in lines[2:]] == ["gridwalk", "tempered"]
    with open(tmp_path / "table.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [row["sampler"] for row in rows] == ["gridwalk", "tempered"]
    for row in rows:
        # 6 states: the exact posterior is enumerated, so the accuracy columns are filled.
        assert 0 <= float(row["max_marginal_error"]) <= 1
        assert float(row["wall_s"]) >= 0 and int(row["chains"]) == 2 and int(row["draws"]) == 40
    # tempered: one solve per replica (4 by default), and one more per replica after the Gibbs step on the
    # shared probability of the default Beta constraint prior.
    assert float(rows[1]["evaluations_per_draw"]) == 4 * 2
    assert "no true_constraints" in stdout


CLI_RUNS = {
    "gridwalk": (["--sampler", "gridwalk", "--flip-ratio", "1", "--step-size", "3"], 6000),
    "informed": (["--sampler", "informed", "--flip-ratio", "1", "--step-size", "3"], 3000),
    "multiflip": (["--sampler", "multiflip", "--flip-ratio", "1", "--step-size", "3", "--flip-scale", "0.7"], 3000),
    "tempered": (["--sampler", "tempered", "--temperatures", "1,0.3,0", "--flip-ratio", "1", "--step-size", "3"], 5000),
    "dhmcgibbs": (["--sampler", "dhmcgibbs"], 1500),
    "dhmcgibbs-modified": (["--sampler", "dhmcgibbs", "--modified"], 1500),
    "mixedhmc": (["--sampler", "mixedhmc"], 1500),
}


@pytest.mark.slow
@pytest.mark.parametrize("run", list(CLI_RUNS))
def test_infer_with_every_sampler_reproduces_the_exact_posterior(capsys, problem, tmp_path, run):
    env_path, demos_path = problem
    options, steps = CLI_RUNS[run]
    out = tmp_path / "posterior.nc"
    status, _, err = _run(
        capsys, "infer", *PAPER_RUN, "--env", env_path, "--demos", demos_path, "--out", out,
        "--steps", steps, "--chains", "4", "--seed", "5", "--init", "prior", "--penalty-prior", PENALTY_PRIOR, *options,
    )  # fmt: skip
    assert status == 0, err
    tree = read_posterior(out)
    with jax.enable_x64(True):
        environment = read_environment(env_path)
        demonstrations = read_demonstrations(demos_path, environment)
        priors = {"penalty_prior": dist.Uniform(-20.0, 0.0), "constraint_prior": dist.Bernoulli(0.5)}  # PAPER_RUN's
        exact = exact_posterior(environment.mdp, demonstrations, **priors)
    assert_close_to_exact(tree, exact, environment.grid_shape)
