"""``bicrl infer`` and ``summarize`` with the default sampler: 4 chains of gibbs, a verdict printed and stored."""

import json

import pytest

from bicrl.io import read_posterior
from tests.cli.helpers import ENV_SPEC, run


@pytest.fixture(scope="module")
def defaults_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("defaults")
    env = folder / "env.json"
    env.write_text(json.dumps(ENV_SPEC))
    demos, posterior = folder / "demos.csv", folder / "posterior.nc"
    from bicrl import cli

    assert cli.main(["simulate", "--env", str(env), "--trajectories", "10", "--beta", "1", "--seed", "0",
                     "--out", str(demos)]) == 0  # fmt: skip
    return {"env": env, "demos": demos, "posterior": posterior}


def test_infer_defaults_run_four_gibbs_chains_and_report_the_verdict(defaults_run, capsys):
    capsys.readouterr()
    status, out, err = run(
        capsys, "infer", "--env", defaults_run["env"], "--demos", defaults_run["demos"],
        "--out", defaults_run["posterior"], "--steps", "400", "--warmup", "100",
    )  # fmt: skip
    assert status == 0, err
    assert "gibbs, 4 chains x 400 draws" in out
    assert "Convergence: worst split R-hat" in out
    tree = read_posterior(defaults_run["posterior"])
    assert tree["posterior"]["constraints"].shape == (4, 400, 3, 3)
    assert "constraint_probability" in tree["posterior"]  # the hierarchical default prior
    assert tree["sample_stats"]["conditional_probability"].dims == ("chain", "draw", "row", "col")
    attrs = tree.attrs
    assert attrs["sampler"] == "gibbs" and attrs["constraint_prior"] == "Beta(1, 9)"
    assert attrs["convergence"] in ("converged", "not converged")
    verdict_line = [line for line in out.splitlines() if line.startswith("Verdict:")][0]
    assert (attrs["convergence"] == "converged") == verdict_line.startswith("Verdict: converged")
    # A warning goes to stderr exactly when the verdict is negative.
    assert ("NOT converged" in err) == (attrs["convergence"] == "not converged")

    status, summary, _ = run(capsys, "summarize", defaults_run["posterior"])
    assert status == 0
    assert "Convergence: worst split R-hat" in summary and "Verdict:" in summary


def test_a_single_grid_walk_chain_is_never_called_converged(defaults_run, capsys, tmp_path):
    out = tmp_path / "one.nc"
    status, stdout, err = run(
        capsys, "infer", "--env", defaults_run["env"], "--demos", defaults_run["demos"], "--out", out,
        "--sampler", "gridwalk", "--chains", "1", "--steps", "200",
    )  # fmt: skip
    assert status == 0
    assert "Verdict: NOT converged" in stdout
    assert "bicrl: warning:" in err and "--chains 4" in err
    assert read_posterior(out).attrs["convergence"] == "not converged"


def test_the_chains_get_one_cpu_device_per_core_before_jax_starts(monkeypatch):
    # main sets the device count before anything starts JAX's backend (reading the environment
    # does), else XLA sees one device and the 4 default chains share one core.
    import argparse
    import os

    from bicrl.cli import _spread_chains_over_cores
    from bicrl.cli.options import DEFAULT_CHAINS

    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    _spread_chains_over_cores(argparse.Namespace(command="infer", chains=1))
    assert "XLA_FLAGS" not in os.environ
    _spread_chains_over_cores(argparse.Namespace(command="demo"))
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=2" and DEFAULT_CHAINS > 1
    # A device count the user set is kept.
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=3")
    _spread_chains_over_cores(argparse.Namespace(command="infer", chains=4))
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=3"
    # Other flags are kept, after the device count (as numpyro.set_host_device_count writes them).
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    _spread_chains_over_cores(argparse.Namespace(command="infer", chains=4))
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=2 --xla_cpu_enable_fast_math=false"
