"""Checks of a command's files and size before any work: outputs that can be written, runs that fit in memory.

Each command module's ``files(args)`` names what it reads and writes as
:class:`bicrl.io.NamedPath` lists; :func:`bicrl.cli.main` refuses, before the command
runs, an output that is an input, a directory or a special file
(:func:`bicrl.io.check_outputs`).
"""

from __future__ import annotations

import os
from pathlib import Path

from bicrl.cli.options import UsageError

__all__ = ["check_memory", "check_output_file", "environment_inputs"]


def check_output_file(path: Path, option: str) -> Path:
    """Refuse, before any work, an output whose folder is missing or that is a folder."""
    if path.is_dir():
        raise UsageError(f"{option}: {path} is a directory, not a file")
    folder = path.parent
    if not folder.is_dir():
        raise UsageError(f"{option}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"{option}: folder {folder} is not writable")
    return path


def check_memory(option: str, what: str, n_bytes: float) -> None:
    """Refuse, before any work, a run whose arrays cannot fit in memory (a typo such as --steps 10**11).

    Without this XLA fails late with RESOURCE_EXHAUSTED, or the run swaps for hours.
    """
    from bicrl.io.bounded_reads import memory_limit

    memory = memory_limit()
    if memory is not None and n_bytes > memory:
        raise UsageError(
            f"{option}: {what} need about {n_bytes / 2**30:.3g} GiB of memory, "
            f"more than this machine's {memory / 2**30:.3g} GiB"
        )


def environment_inputs(env) -> list:
    """ENV.json ``env`` and the ``.npy`` transitions it names, as ``--env`` inputs."""
    from bicrl.io import NamedPath, environment_files

    env_path, *arrays = environment_files(env)
    return [
        NamedPath("--env", env_path),
        *(NamedPath("--env", path, f"the transitions of {env_path}") for path in arrays),
    ]
