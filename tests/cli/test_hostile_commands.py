"""Hostile command lines and files: :func:`bicrl.cli.main` in-process, the sampler replaced by a stub.

No example compiles anything; each checks a one-line error, exit status 2 and an untouched
pre-existing output file.

Part of the hostile-input suite (:mod:`tests.hostile_helpers`): any other outcome (a
traceback, a warning, a hang, a touched output) fails the property.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bicrl import cli
from bicrl.samplers import registry
from tests.cli.helpers import PAPER_RUN
from tests.hostile_helpers import (
    FAST,
    FEW,
    GRID_SPEC,
    StubReachedError,
    demonstration_csvs,
    mutated_specs,
    scratch_folder,
)

# The float32 limits (numbers above 3.4e38, a gamma that rounds to 1) are part of what is tested.
pytestmark = pytest.mark.usefixtures("float32")


# --------------------------------------------------------------------------- the command line


def assert_one_line_error(status, err):
    assert status == 2, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("bicrl: error: ")
    assert "Traceback" not in err
    return lines[0]


@contextlib.contextmanager
def no_work():
    """Replace sampling and simulation by stubs raising StubReachedError (the input was valid)."""

    def refuse(*args, **kwargs):
        raise StubReachedError

    import bicrl.model.demonstrations as demonstrations_module

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(registry, "run_sampler", refuse)
        patch.setattr(demonstrations_module, "simulate_boltzmann_demonstrations", refuse)
        yield


def run_cli(argv):
    """``main(argv)`` -> (status or None where a stub was reached, stderr)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            status = cli.main([str(arg) for arg in argv])
        except StubReachedError:
            status = None
    return status, err.getvalue()


GOOD_DEMOS = b"row,col,action\n2,2,0\n1,2,2\n"


@st.composite
def cli_files(draw):
    """(env bytes, demos bytes, which one is hostile)."""
    which = draw(st.sampled_from(["env", "demos"]))
    if which == "env":
        spec, _, _ = draw(mutated_specs("gridworld"))
        env = json.dumps(spec).encode() if draw(st.integers(0, 5)) else draw(st.binary(max_size=20))
        return env, GOOD_DEMOS, which
    return json.dumps(GRID_SPEC).encode(), draw(demonstration_csvs()), which


@FEW
@given(files=cli_files())
def test_cli_infer_with_hostile_files(files):
    env_bytes, demos_bytes, which = files
    with scratch_folder() as folder, no_work():
        env, demos, out = folder / "env.json", folder / "demos.csv", folder / "posterior.nc"
        env.write_bytes(env_bytes)
        demos.write_bytes(demos_bytes)
        out.write_bytes(b"precious")
        status, err = run_cli(["infer", *PAPER_RUN, "--env", env, "--demos", demos, "--out", out])
        if status is not None:
            line = assert_one_line_error(status, err)
            assert str(env if which == "env" else demos) in line or str(env) in line, line
        assert out.read_bytes() == b"precious"
        assert sorted(os.listdir(folder)) == ["demos.csv", "env.json", "posterior.nc"]


INFER_OPTIONS = [
    "--steps",
    "--warmup",
    "--chains",
    "--seed",
    "--beta",
    "--flip-ratio",
    "--step-size",
    "--penalty-prior",
    "--constraint-prior",
    "--init",
    "--sampler",
]
option_values = st.one_of(
    st.integers(-3, 5).map(str),
    st.sampled_from(
        [
            "0",
            "-1",
            "nan",
            "inf",
            "1e400",
            "1e39",
            str(2**32),
            str(10**12),
            "9" * 5000,
            "",
            "x",
            "1.5",
            "Uniform(-30, 0)",
            "Uniform(-1e39, 0)",
            "Normal(0, 1)",
            "Beta(1, 1)",
            "Bernoulli(2)",
            "TruncatedNormal(100, 1, high=0)",
            "all_off",
            "nuts",
            "--out",
        ]
    ),
    st.text(max_size=5),
)


@FAST
@given(option=st.sampled_from(INFER_OPTIONS), value=option_values)
def test_cli_infer_with_hostile_options(option, value):
    with scratch_folder() as folder, no_work():
        env, demos, out = folder / "env.json", folder / "demos.csv", folder / "posterior.nc"
        env.write_text(json.dumps(GRID_SPEC))
        demos.write_bytes(GOOD_DEMOS)
        out.write_bytes(b"precious")
        status, err = run_cli(["infer", *PAPER_RUN, "--env", env, "--demos", demos, "--out", out, option, value])
        if status is not None:
            line = assert_one_line_error(status, err)
            assert option in line or "argument" in line or "--out" in line, line
        assert out.read_bytes() == b"precious"
        assert sorted(os.listdir(folder)) == ["demos.csv", "env.json", "posterior.nc"]


SIMULATE_OPTIONS = ["--trajectories", "--beta", "--seed", "--max-length"]


@FEW
@given(option=st.sampled_from(SIMULATE_OPTIONS), value=option_values)
def test_cli_simulate_with_hostile_options(option, value):
    with scratch_folder() as folder, no_work():
        env, out = folder / "env.json", folder / "demos.csv"
        env.write_text(json.dumps(GRID_SPEC))
        out.write_bytes(b"precious")
        argv = {"--trajectories": "3", "--beta": "1", "--seed": "0", option: value}
        status, err = run_cli(["simulate", "--env", env, "--out", out, *sum(argv.items(), ())])
        if status is not None:
            line = assert_one_line_error(status, err)
            assert option in line or "argument" in line, line
        assert out.read_bytes() == b"precious"
        assert sorted(os.listdir(folder)) == ["demos.csv", "env.json"]


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["infer", *PAPER_RUN, "--steps", str(10**11)], "--steps: "),
        (["infer", *PAPER_RUN, "--chains", str(10**9)], "--steps: "),
        (["simulate", "--trajectories", str(10**10)], "--trajectories: "),
        (["simulate", "--max-length", str(10**10)], "--trajectories: "),
    ],
)
def test_cli_refuses_runs_too_large_for_memory_before_any_work(tmp_path, argv, fragment):
    env, demos, out = tmp_path / "env.json", tmp_path / "demos.csv", tmp_path / "out"
    env.write_text(json.dumps(GRID_SPEC))
    demos.write_bytes(GOOD_DEMOS)
    out.write_bytes(b"precious")
    command, *options = argv
    files = ["--env", env, "--demos", demos] if command == "infer" else ["--env", env]
    defaults = [] if command == "infer" else ["--trajectories", "3", "--beta", "1", "--seed", "0"]
    with no_work():
        status, err = run_cli([command, *files, "--out", out, *defaults, *options])
    assert fragment in assert_one_line_error(status, err)
    assert out.read_bytes() == b"precious"


@pytest.mark.parametrize(("option", "value"), [("--beta", "1e39"), ("--step-size", "1e39"), ("--steps", "9" * 5000)])
def test_cli_numbers_beyond_float32_or_int_limits(tmp_path, option, value):
    env, demos, out = tmp_path / "env.json", tmp_path / "demos.csv", tmp_path / "posterior.nc"
    env.write_text(json.dumps(GRID_SPEC))
    demos.write_bytes(GOOD_DEMOS)
    with no_work():
        status, err = run_cli(["infer", *PAPER_RUN, "--env", env, "--demos", demos, "--out", out, option, value])
    line = assert_one_line_error(status, err)
    assert line.startswith(f"bicrl: error: {option}: ") and len(line) < 200, line
    assert not out.exists()


@FEW
@given(content=st.binary(max_size=64))
def test_cli_summarize_of_arbitrary_bytes(content):
    with scratch_folder() as folder:
        posterior = folder / "posterior.nc"
        posterior.write_bytes(content)
        status, err = run_cli(["summarize", posterior])
        assert str(posterior) in assert_one_line_error(status, err)
        assert posterior.read_bytes() == content


@pytest.mark.parametrize(
    ("name", "content", "fragment"),
    [
        ("env.json", b"\xff\xfe{}", "env.json: line 1: not valid UTF-8"),
        ("env.json", json.dumps({**GRID_SPEC, "gamma": 10**400}).encode(), "env.json: gamma: must be finite"),
        ("demos.csv", b"state,action\n" + b"9" * 5000 + b",0\n", "demos.csv: line 2: state"),
        ("demos.csv", b"state;action\n1;0\n", "demos.csv: line 1: header must be"),
    ],
)
def test_cli_subprocess_errors_are_one_line_and_leave_the_output(tmp_path, name, content, fragment):
    files = {"env.json": json.dumps(GRID_SPEC).encode(), "demos.csv": GOOD_DEMOS, name: content}
    for file_name, file_content in files.items():
        (tmp_path / file_name).write_bytes(file_content)
    out = tmp_path / "posterior.nc"
    out.write_bytes(b"precious")
    argv = ["infer", *PAPER_RUN, "--env", "env.json", "--demos", "demos.csv", "--out", "posterior.nc", "--steps", "5"]
    result = subprocess.run(
        [sys.executable, "-m", "bicrl.cli", *argv], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr.startswith("bicrl: error: ") and fragment in result.stderr, result.stderr
    assert out.read_bytes() == b"precious"
    assert sorted(os.listdir(tmp_path)) == ["demos.csv", "env.json", "posterior.nc"]
