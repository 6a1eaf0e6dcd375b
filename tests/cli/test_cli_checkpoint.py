"""``bicrl infer --checkpoint-every`` / ``--resume``: a killed or interrupted run resumes to the same draws.

The kill is real: a subprocess is sent SIGKILL (or SIGINT) right after its k-th checkpoint
report, with k drawn from a seeded generator, and then resumed; the resumed posterior is
compared, bit for bit, with an uninterrupted run of the same command.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from bicrl import cli
from bicrl.checkpoint import checkpoint_path
from bicrl.cli.infer import run_identity
from bicrl.io import read_posterior
from tests.cli.helpers import ENV_SPEC, PAPER_RUN

STEPS = 240
EVERY = 20


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("checkpoint")
    env = folder / "env.json"
    env.write_text(json.dumps(ENV_SPEC))
    demos = folder / "demos.csv"
    assert (
        cli.main(
            ["simulate", "--env", str(env), "--trajectories", "8", "--beta", "1", "--seed", "0", "--out", str(demos)]
        )
        == 0
    )
    reference = folder / "reference.nc"
    assert cli.main(_infer_argv(env, demos, reference)) == 0
    return {"env": env, "demos": demos, "reference": reference}


def _infer_argv(env, demos, out, *extra):
    return [
        "infer",
        *PAPER_RUN,
        "--env",
        str(env),
        "--demos",
        str(demos),
        "--out",
        str(out),
        "--steps",
        str(STEPS),
        "--warmup",
        "10",
        "--chains",
        "2",
        "--seed",
        "11",
        "--flip-ratio",
        "3",
        *[str(value) for value in extra],
    ]


def _assert_same_posterior(path, reference):
    ours, theirs = read_posterior(path), read_posterior(reference)
    for name in ("constraints", "penalty"):
        np.testing.assert_array_equal(ours["posterior"][name].values, theirs["posterior"][name].values)
    # The per-move-type rates too: they difference counters that a resumed run must continue (NaN at draw 0).
    for name in ("lp", "acceptance_rate", "flip_rate", "penalty_accept_rate"):
        np.testing.assert_array_equal(ours["sample_stats"][name].values, theirs["sample_stats"][name].values)


# The child pauses after its n-th checkpoint report, so that the signal sent on reading that
# report reaches a run that is still going, however far the reader lags behind (the rest of a
# run this small takes milliseconds).
_PAUSING_CLI = """
import signal, sys, time

# A process started in the background by a non-interactive shell inherits SIGINT ignored, and
# Python then installs no KeyboardInterrupt handler: the test's Ctrl-C must reach the run anyway.
signal.signal(signal.SIGINT, signal.default_int_handler)

class PauseAfterCheckpointReports:
    # print() writes the message, then the line end: the pause follows the line end of a report.
    def __init__(self, stream):
        self.stream, self.in_report, self.reports = stream, False, 0

    def write(self, text):
        written = self.stream.write(text)
        if self.in_report and text.endswith(chr(10)):
            self.reports += 1
            if self.reports == REPORT:
                self.stream.flush()
                time.sleep(PAUSE)
        self.in_report = text.startswith("bicrl: checkpoint:") and not text.endswith(chr(10))
        return written

    def __getattr__(self, name):
        return getattr(self.stream, name)

sys.stderr = PauseAfterCheckpointReports(sys.stderr)
from bicrl.cli import main
sys.exit(main(sys.argv[1:]))
"""
PAUSE_SECONDS = 5.0


def _run_until_checkpoint(argv, n_checkpoints: int, stop_signal):
    """Start ``bicrl`` in a subprocess and send ``stop_signal`` right after its n-th checkpoint report."""
    process = subprocess.Popen(
        [
            sys.executable,
            "-c",
            _PAUSING_CLI.replace("PAUSE", repr(PAUSE_SECONDS)).replace("REPORT", str(n_checkpoints)),
            *argv,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    seen = 0
    lines = []
    for line in process.stderr:
        lines.append(line)
        if line.startswith("bicrl: checkpoint:"):
            seen += 1
            if seen == n_checkpoints:
                process.send_signal(stop_signal)
                break
    remaining = process.communicate(timeout=600)[1]
    return process.returncode, "".join(lines) + remaining


def interrupted_run_resumes_to_the_reference(env, demos, folder, options, sites=("constraints", "penalty")):
    """Run ``infer`` once whole and once Ctrl-C'd after its 3rd checkpoint and resumed; return the resumed posterior.

    Asserts that the interruption was reported and that ``sites`` are the uninterrupted run's, draw for draw.
    """
    import signal

    from bicrl import cli

    reference = folder / "reference.nc"
    assert cli.main(_infer_argv(env, demos, reference, *options)) == 0
    resumed = folder / "resumed.nc"
    argv = _infer_argv(env, demos, resumed, *options)
    status, err = _run_until_checkpoint(argv, 3, signal.SIGINT)
    assert status != 0 and "interrupted" in err, err
    assert cli.main([*argv, "--resume"]) == 0
    ours, theirs = read_posterior(resumed), read_posterior(reference)
    for name in sites:
        np.testing.assert_array_equal(ours["posterior"][name].values, theirs["posterior"][name].values, err_msg=name)
    return ours


@pytest.mark.parametrize("seed", [0, 1])
def test_sigkill_at_a_random_checkpoint_then_resume_gives_identical_draws(inputs, tmp_path, seed):
    out = tmp_path / "posterior.nc"
    total_checkpoints = (STEPS + 10) // EVERY
    n_checkpoints = int(np.random.default_rng(seed).integers(1, total_checkpoints))
    argv = _infer_argv(inputs["env"], inputs["demos"], out, "--checkpoint-every", EVERY)
    status, err = _run_until_checkpoint(argv, n_checkpoints, signal.SIGKILL)
    assert status == -signal.SIGKILL, err
    assert not out.exists()
    assert checkpoint_path(out).is_file()

    assert cli.main([*argv, "--resume"]) == 0
    _assert_same_posterior(out, inputs["reference"])
    assert not checkpoint_path(out).exists()  # the complete posterior replaces it


def test_ctrl_c_leaves_a_valid_resumable_posterior(inputs, tmp_path):
    import arviz as az

    out = tmp_path / "posterior.nc"
    argv = _infer_argv(inputs["env"], inputs["demos"], out, "--checkpoint-every", EVERY)
    status, err = _run_until_checkpoint(argv, 4, signal.SIGINT)
    assert status == 130, err
    assert "Traceback" not in err
    partial = az.from_netcdf(out)
    kept = partial["posterior"].sizes["draw"]
    assert 1 <= kept < STEPS
    reference = read_posterior(inputs["reference"])
    np.testing.assert_array_equal(
        partial["posterior"]["penalty"].values, reference["posterior"]["penalty"].values[:, :kept]
    )
    assert "interrupted" in partial.attrs["complete"]
    partial.close()  # xarray caches open files by path: let the resumed run's file be read afresh

    assert cli.main([*argv, "--resume"]) == 0
    _assert_same_posterior(out, inputs["reference"])


def test_resume_refuses_other_settings_and_missing_checkpoints(inputs, tmp_path, capsys):
    out = tmp_path / "posterior.nc"
    assert cli.main(_infer_argv(inputs["env"], inputs["demos"], out, "--resume")) == 2
    assert "--resume: no checkpoint at" in capsys.readouterr().err

    checkpoint_path(out).write_bytes(b"not a checkpoint")
    assert cli.main(_infer_argv(inputs["env"], inputs["demos"], out, "--resume")) == 2
    assert "not a readable bicrl checkpoint" in capsys.readouterr().err

    # A fresh run does not overwrite an unfinished run's checkpoint.
    assert cli.main(_infer_argv(inputs["env"], inputs["demos"], out)) == 2
    err = capsys.readouterr().err
    assert "holds an unfinished run" in err and len(err.splitlines()) == 1
    assert checkpoint_path(out).read_bytes() == b"not a checkpoint"


def test_resume_with_different_options_is_refused(inputs, tmp_path, capsys):
    from bicrl.checkpoint import write_checkpoint
    from bicrl.samplers.chunked import ChunkProgress

    out = tmp_path / "posterior.nc"
    argv = _infer_argv(inputs["env"], inputs["demos"], out)
    identity = run_identity(cli.build_parser().parse_args(argv))
    write_checkpoint(checkpoint_path(out), ChunkProgress(0, 1, 0, [np.zeros(1)], {}), identity)
    changed = [value if value != "11" else "12" for value in argv]  # another seed
    assert cli.main([*changed, "--resume"]) == 2
    err = capsys.readouterr().err
    assert "other settings" in err and "seed: 11 in the checkpoint, 12 now" in err


def test_sigterm_is_handled_as_ctrl_c(inputs, tmp_path):
    """A batch scheduler's SIGTERM: the draws so far and a checkpoint are written, exit 143, and the resume is exact."""
    out = tmp_path / "posterior.nc"
    argv = _infer_argv(inputs["env"], inputs["demos"], out, "--checkpoint-every", EVERY)
    status, err = _run_until_checkpoint(argv, 3, signal.SIGTERM)
    assert status == 143, err
    assert "Traceback" not in err
    assert "interrupted: wrote" in err
    partial = read_posterior(out)
    assert "interrupted" in partial.attrs["complete"]
    assert 1 <= partial["posterior"].sizes["draw"] < STEPS
    assert checkpoint_path(out).is_file()

    assert cli.main([*argv, "--resume"]) == 0
    _assert_same_posterior(out, inputs["reference"])


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_any_sequence_of_interruptions_and_resumes_gives_the_uninterrupted_draws(inputs, tmp_path, seed):
    """Property: a seeded sequence of SIGKILL, SIGINT and SIGTERM at random checkpoints, each followed by a resume."""
    rng = np.random.default_rng(seed)
    out = tmp_path / "posterior.nc"
    argv = _infer_argv(inputs["env"], inputs["demos"], out, "--checkpoint-every", EVERY)
    expected_status = {signal.SIGKILL: -signal.SIGKILL, signal.SIGINT: 130, signal.SIGTERM: 143}
    resume = []
    for _ in range(int(rng.integers(2, 4))):
        stop_signal = [signal.SIGKILL, signal.SIGINT, signal.SIGTERM][int(rng.integers(3))]
        # Each run writes at least one checkpoint before it is stopped; a resumed run's first one is new.
        status, err = _run_until_checkpoint([*argv, *resume], int(rng.integers(1, 4)), stop_signal)
        if status == 0:
            break  # the run finished before its n-th checkpoint: nothing left to interrupt
        assert status == expected_status[stop_signal], err
        assert checkpoint_path(out).is_file()
        resume = ["--resume"]
    if checkpoint_path(out).exists():
        assert cli.main([*argv, "--resume"]) == 0
    _assert_same_posterior(out, inputs["reference"])
    assert not checkpoint_path(out).exists()
