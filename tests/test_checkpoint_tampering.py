"""A tampered but well-formed checkpoint is refused by ``bicrl infer --resume``, naming the file and the field.

Each case writes a checkpoint with :func:`bicrl.checkpoint.write_checkpoint` (so its
structure and digest are right) that holds what a run of the command cannot: the old
reader resumed from all of them into a posterior with the wrong draws. The sampler is
replaced by one that fails the test if it is called: every refusal comes before sampling.
"""

from __future__ import annotations

import io
import json
import zipfile
from typing import NamedTuple

import numpy as np
import pytest

from bicrl import cli
from bicrl.checkpoint import checkpoint_path, read_checkpoint, write_checkpoint
from bicrl.cli.infer import run_identity
from bicrl.cli.options import check_kernel_options
from bicrl.samplers import registry
from bicrl.samplers.chunked import ChunkProgress
from tests.cli.helpers import PAPER_RUN, assert_one_line_error, run, write_problem

STEPS, WARMUP, CHAINS, N_STATES = 20, 4, 2, 9


class FakeState(NamedTuple):
    """A state shaped as a kernel's: the position ``z`` (leaf paths ``.z['constraints']``) and a counter."""

    z: dict
    i: np.ndarray


@pytest.fixture
def files(tmp_path, monkeypatch):
    problem = write_problem(tmp_path)
    env, demos = problem["env"], problem["demos"]
    out = tmp_path / "posterior.nc"
    argv = [
        "infer",
        *PAPER_RUN,
        "--env",
        env,
        "--demos",
        demos,
        "--out",
        out,
        "--steps",
        STEPS,
        "--warmup",
        WARMUP,
        "--chains",
        CHAINS,
        "--resume",
    ]
    argv = [str(value) for value in argv]
    args = cli.build_parser().parse_args(argv)
    check_kernel_options(args)
    identity = run_identity(args)

    def must_not_sample(*arguments, **keywords):
        raise AssertionError("the sampler ran on a checkpoint that should have been refused")

    monkeypatch.setattr(registry, "run_sampler", must_not_sample)
    return {"argv": argv, "identity": identity, "checkpoint": checkpoint_path(out)}


def valid_progress(steps_done: int = 14) -> ChunkProgress:
    """What a run of the fixture's command holds after ``steps_done`` steps: 10 kept draws per chain."""
    kept = max(0, steps_done - WARMUP)
    rng = np.random.default_rng(0)
    draws = {
        "z": {
            "constraints": rng.integers(0, 2, (CHAINS, kept, N_STATES)).astype(np.int32),
            "penalty": rng.uniform(-30, 0, (CHAINS, kept)).astype(np.float32),
        },
        "potential_energy": np.ones((CHAINS, kept), np.float32),
    }
    state = FakeState(
        z={"constraints": np.zeros((CHAINS, N_STATES), np.int32), "penalty": np.full(CHAINS, -5.0, np.float32)},
        i=np.full(CHAINS, steps_done, np.int32),
    )
    return ChunkProgress(steps_done, STEPS + WARMUP, WARMUP, state, draws)


def with_draws(progress: ChunkProgress, **changes) -> ChunkProgress:
    return progress._replace(draws={**progress.draws, "z": {**progress.draws["z"], **changes}})


def with_state(progress: ChunkProgress, **changes) -> ChunkProgress:
    return progress._replace(state=progress.state._replace(z={**progress.state.z, **changes}))


def _tampered():
    good = valid_progress()
    z = good.draws["z"]
    seven = z["constraints"].copy()
    seven[1, 3, 4] = 7
    return {
        "draws cut": (with_draws(good, penalty=z["penalty"][:, :-3]), "draws/z/penalty: shape (2, 7)"),
        "draws removed": (good._replace(draws={}), "draws/z: holds sites []"),
        "position changed": (
            good._replace(steps_done=18),
            "draws/z/constraints: shape (2, 10, 9), expected (2, 14, 9)",
        ),
        "negative steps done": (
            valid_progress(0)._replace(steps_done=-5),
            "position: steps done -5 outside [0, 24]",
        ),
        "10**12 total steps": (good._replace(total_steps=10**12), "position: total steps 1000000000000"),
        "another warm-up": (good._replace(first_kept_step=0), "position: first kept step 0"),
        "state bit of 7": (
            with_state(good, constraints=np.full((CHAINS, N_STATES), 7, np.int32)),
            "state/0 (.z['constraints']): holds 7, outside 0 or 1",
        ),
        "draw bit of 7": (with_draws(good, constraints=seven), "draws/z/constraints: holds 7"),
        "penalty +50": (
            with_state(good, penalty=np.full(CHAINS, 50.0, np.float32)),
            "state/1 (.z['penalty']): holds 50.0, outside the support of Uniform(-30, 0)",
        ),
        "NaN penalty draw": (
            with_draws(good, penalty=np.full_like(z["penalty"], np.nan)),
            "draws/z/penalty: holds nan",
        ),
        "float draws": (
            with_draws(good, constraints=z["constraints"].astype(np.float32)),
            "draws/z/constraints: dtype float32, expected integers",
        ),
        "an extra site": (
            with_draws(good, extra=z["penalty"]),
            "draws/z: holds sites ['constraints', 'extra', 'penalty']",
        ),
    }


TAMPERED = _tampered()


@pytest.mark.parametrize("case", sorted(TAMPERED))
def test_a_tampered_checkpoint_is_refused_before_sampling(files, capsys, case):
    progress, fragment = TAMPERED[case]
    write_checkpoint(files["checkpoint"], progress, files["identity"])
    status, _, err = run(capsys, *files["argv"])
    assert_one_line_error(status, err, f"{files['checkpoint']}: {fragment}")


def test_the_untampered_checkpoint_passes_every_check(files):
    """The control: the same checkpoint unchanged reaches the sampler (which then fails the test on purpose)."""
    write_checkpoint(files["checkpoint"], valid_progress(), files["identity"])
    with pytest.raises(AssertionError, match="the sampler ran"):
        cli.main(files["argv"])


def _rewrite(path, change):
    """Rewrite the zip members of ``path`` through ``change(name, bytes) -> bytes`` (no digest update)."""
    with zipfile.ZipFile(path) as archive:
        members = [(info.filename, archive.read(info)) for info in archive.infolist()]
    with zipfile.ZipFile(path, "w") as archive:
        for name, data in members:
            archive.writestr(name, change(name, data))


def _npy_bytes(array) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def test_an_edited_array_fails_the_payload_digest(files, capsys):
    write_checkpoint(files["checkpoint"], valid_progress(), files["identity"])
    assert "payload_sha256" in np.load(files["checkpoint"])["identity"].item()
    changed = valid_progress().draws["z"]["penalty"].copy()
    changed[0, 0] = -1.0  # still inside the prior: only the digest can tell
    _rewrite(
        files["checkpoint"],
        lambda name, data: _npy_bytes(changed) if name == "draws/z/penalty.npy" else data,
    )
    status, _, err = run(capsys, *files["argv"])
    assert_one_line_error(status, err, f"{files['checkpoint']}: payload_sha256: the arrays do not match")


def _identity_bytes(text: str) -> bytes:
    return _npy_bytes(np.asarray(text))


@pytest.mark.parametrize(
    ("identity_text", "fragment"),
    [
        ("[1, 2]", "identity: must be a JSON dict, got list"),
        ('{"seed": 1, "seed": 2}', "identity: not valid JSON (key 'seed' appears twice)"),
        ("{" * 100_000, "identity: not valid JSON"),
    ],
)
def test_an_identity_that_is_not_one_json_object_is_refused(files, capsys, identity_text, fragment):
    write_checkpoint(files["checkpoint"], valid_progress(), files["identity"])
    _rewrite(files["checkpoint"], lambda name, data: _identity_bytes(identity_text) if name == "identity.npy" else data)
    status, _, err = run(capsys, *files["argv"])
    assert_one_line_error(status, err, f"{files['checkpoint']}: {fragment}")


def test_a_member_header_declaring_a_huge_array_is_refused_not_allocated(files, capsys):
    write_checkpoint(files["checkpoint"], valid_progress(), files["identity"])
    # A 72-byte .npy header that claims 4 * 10**12 int64 values (32 TB), and no data.
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<i8", "fortran_order": False, "shape": (10**6, 4, 10**6)})
    _rewrite(files["checkpoint"], lambda name, data: header.getvalue() if name == "position.npy" else data)
    status, _, err = run(capsys, *files["argv"])
    assert_one_line_error(status, err, "position of shape (1000000, 4, 1000000): 32000000000000 bytes declared")


@pytest.mark.parametrize(
    ("extra_member", "fragment"),
    [
        ("draws/z.npy", "draws/z/constraints: clashes with the array draws/z"),
        ("state_key/0.npy", "state_key/0: clashes with another state leaf of index 0"),
    ],
)
def test_clashing_member_names_are_refused(files, capsys, extra_member, fragment, tmp_path):
    write_checkpoint(files["checkpoint"], valid_progress(), files["identity"])
    with zipfile.ZipFile(files["checkpoint"]) as archive:
        members = {info.filename: archive.read(info) for info in archive.infolist()}
    members[extra_member] = _npy_bytes(np.zeros(2, np.uint32))
    # Keep the digest right, so that the clash itself is what is refused.
    from bicrl.checkpoint import payload_digest

    arrays = {name.removesuffix(".npy"): np.load(io.BytesIO(data)) for name, data in members.items()}
    identity = {**files["identity"], "payload_sha256": payload_digest(arrays)}
    members["identity.npy"] = _identity_bytes(json.dumps(identity, sort_keys=True))
    with zipfile.ZipFile(files["checkpoint"], "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    status, _, err = run(capsys, *files["argv"])
    assert_one_line_error(status, err, f"{files['checkpoint']}: {fragment}")


def test_a_checkpoint_that_is_not_a_regular_file_is_refused(files, capsys):
    files["checkpoint"].mkdir()
    status, _, err = run(capsys, *files["argv"])
    assert status == 2 and "Traceback" not in err


def test_read_checkpoint_returns_the_state_paths(tmp_path):
    path = write_checkpoint(tmp_path / "c.npz", valid_progress(), {"seed": 1})
    identity, progress, state_paths = read_checkpoint(path)
    assert identity == {"seed": 1}
    assert state_paths == [".z['constraints']", ".z['penalty']", ".i"]
    assert progress.steps_done == 14 and progress.draws["z"]["penalty"].shape == (CHAINS, 10)
