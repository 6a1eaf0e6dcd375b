"""Checkpoints of chunked MCMC runs: where they live, and a run that writes them and resumes from one.

:func:`run_with_checkpoints` writes a checkpoint next to the output every so many steps
and on Ctrl-C, and with ``resume`` continues from one, refused unless its ``identity`` (a
JSON object that says which run this is: sampler and its settings, seed, steps, chains,
priors, digests of the input files, :func:`file_digest`) equals the command's and its
values pass :mod:`bicrl.checkpoint_checks`. The file itself (what it holds, how it is
written atomically and read defensively) is :mod:`bicrl.checkpoint_file`, whose functions
are re-exported here.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from bicrl.checkpoint_checks import ExpectedRun, validate_checkpoint

# Re-exported: the file format lived here before it had a module of its own.
from bicrl.checkpoint_file import Checkpoint, payload_digest, read_checkpoint, write_checkpoint
from bicrl.samplers.chunk_progress import ChunkProgress
from bicrl.samplers.hooks import RunHooks

__all__ = [
    "CHECKPOINT_SUFFIX",
    "Checkpoint",
    "CheckpointedRun",
    "remove_checkpoint",
    "run_with_checkpoints",
    "checkpoint_path",
    "file_digest",
    "payload_digest",
    "identity_differences",
    "read_checkpoint",
    "write_checkpoint",
]

CHECKPOINT_SUFFIX = ".checkpoint.npz"


def checkpoint_path(output) -> Path:
    """The checkpoint next to an output file: ``POSTERIOR.nc`` -> ``POSTERIOR.nc.checkpoint.npz``."""
    output = Path(output)
    return output.with_name(output.name + CHECKPOINT_SUFFIX)


def file_digest(path) -> str:
    """SHA-256 of a file's bytes (hex), to recognise the same input at resume."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def identity_differences(saved: dict, current: dict) -> list[str]:
    """Human-readable differences between a checkpoint's identity and the current run's."""
    differences = []
    for key in sorted(set(saved) | set(current)):
        if saved.get(key) != current.get(key):
            differences.append(f"{key}: {saved.get(key)!r} in the checkpoint, {current.get(key)!r} now")
    return differences


class CheckpointedRun(NamedTuple):
    """Outcome of :func:`run_with_checkpoints`.

    Attributes
    ----------
    mcmc : ChunkedMCMC
        Finished, or stopped by Ctrl-C (or SIGTERM) with the draws made so far.
    interrupted : bool
    resumed_at : int or None
        Steps already done when the run resumed from a checkpoint.
    interrupt : KeyboardInterrupt or None
        What stopped it (a :class:`bicrl.cli.termination.Terminated` for SIGTERM), for the exit status.
    """

    mcmc: Any
    interrupted: bool
    resumed_at: int | None
    interrupt: BaseException | None = None


def _report_checkpoint(path: Path, progress: ChunkProgress) -> None:
    print(
        f"bicrl: checkpoint: {progress.steps_done}/{progress.total_steps} steps in {path}", file=sys.stderr, flush=True
    )


def run_with_checkpoints(
    run: Callable[[RunHooks], Any],
    output,
    identity: dict,
    *,
    checkpoint_every: int | None = None,
    resume: bool = False,
    progress_bar: bool = False,
    report: Callable[[Path, ChunkProgress], None] = _report_checkpoint,
    expected: ExpectedRun | None = None,
) -> CheckpointedRun:
    """Call ``run(hooks)`` with checkpoints next to ``output``.

    ``run`` samples through a :class:`~bicrl.samplers.chunked.ChunkedMCMC` and hands
    ``hooks`` (a :class:`~bicrl.samplers.hooks.RunHooks`) to it, as
    ``run_sampler(..., hooks=hooks)`` does; the hooks carry the chunk size, the checkpoint
    callback, the checkpoint to resume and the progress bar, and give back the MCMC after
    Ctrl-C.

    - Every ``checkpoint_every`` steps the draws so far and the sampler state are written
      atomically to :func:`checkpoint_path` ``(output)`` (and ``report`` is called).
    - With ``resume``, the run continues from that checkpoint; it is refused unless the
      checkpoint's ``identity`` equals this run's and its values agree with ``expected``
      (:func:`bicrl.checkpoint_checks.validate_checkpoint`), all before ``run`` is called.
    - Without ``resume``, an existing checkpoint is refused (it holds an unfinished run that
      a fresh run would overwrite).
    - Ctrl-C (or SIGTERM, see :mod:`bicrl.cli.termination`) during sampling writes a checkpoint of
      everything sampled so far and returns with ``interrupted`` set (before the first chunk
      it propagates).

    Raises
    ------
    ValueError
        Naming ``--resume`` or ``--out``, before anything runs.
    """
    path = checkpoint_path(output)
    progress = None
    resumed_at = None
    if resume:
        if not path.is_file():
            raise ValueError(f"--resume: no checkpoint at {path} (nothing to resume)")
        saved_identity, progress, state_paths = read_checkpoint(path)
        differences = identity_differences(saved_identity, identity)
        if differences:
            raise ValueError(f"--resume: {path} was written by a run with other settings: " + "; ".join(differences))
        if expected is not None:
            validate_checkpoint(path, progress, state_paths, expected)
        resumed_at = progress.steps_done
    elif path.exists():
        raise ValueError(
            f"--out: {path} holds an unfinished run: continue it with --resume, or delete it to start afresh"
        )

    def save(progress: ChunkProgress) -> None:
        write_checkpoint(path, progress, identity)
        report(path, progress)

    hooks = RunHooks(checkpoint_every, save if checkpoint_every else None, progress, progress_bar)
    try:
        mcmc = run(hooks)
    except KeyboardInterrupt as interrupt:
        mcmc = hooks.mcmc
        if mcmc is None or mcmc._position is None:
            raise
        save(mcmc.progress())
        return CheckpointedRun(mcmc, True, resumed_at, interrupt)
    return CheckpointedRun(mcmc, False, resumed_at)


def remove_checkpoint(output) -> None:
    """Delete the checkpoint of ``output`` once ``output`` holds the complete run."""
    checkpoint_path(output).unlink(missing_ok=True)
