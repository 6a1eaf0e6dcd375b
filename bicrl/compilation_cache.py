"""JAX's persistent compilation cache for bicrl: compile a sampler once per machine, not once per run.

A sampler's programs take seconds to compile on a CPU (value iteration inside a scan of
moves); JAX can keep the compiled executables on disk, keyed by the program, the JAX
version and the flags, so that the next run of the same problem shape starts at once.
The command line turns it on; from Python call :func:`enable_compilation_cache`.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = ["CACHE_ENVIRONMENT_VARIABLE", "active_cache_dir", "default_cache_dir", "enable_compilation_cache"]

CACHE_ENVIRONMENT_VARIABLE = "BICRL_CACHE_DIR"
"""Names the cache folder; set it to the empty string to turn the cache off."""


def default_cache_dir() -> Path | None:
    """``$BICRL_CACHE_DIR``, else ``$XDG_CACHE_HOME/bicrl/jax`` (``~/.cache/bicrl/jax``); None when turned off."""
    configured = os.environ.get(CACHE_ENVIRONMENT_VARIABLE)
    if configured is not None:
        return Path(configured) if configured.strip() else None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "bicrl" / "jax"


def enable_compilation_cache(path=None) -> Path | None:
    """Keep every compiled program in ``path``.

    Every one, however quick to compile: a sampler's start makes ~130 small programs (prior
    draws, starting points, eager steps) that together compiled for several seconds in
    every run while only the big ones were kept.

    Parameters
    ----------
    path : str or Path, optional
        Default :func:`default_cache_dir`.

    Returns
    -------
    Path or None
        The folder in use; None if the cache is turned off or the folder cannot be made
        (a cache is an optimisation: its absence is never an error).
    """
    folder = Path(path) if path is not None else default_cache_dir()
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(folder, os.W_OK | os.X_OK):
        return None
    settings = {
        "jax_compilation_cache_dir": str(folder),
        "jax_persistent_cache_min_compile_time_secs": 0,
        "jax_persistent_cache_min_entry_size_bytes": 0,
    }
    if "jax" in sys.modules:
        import jax

        for name, value in settings.items():
            jax.config.update(name, value)
    else:
        # Read by JAX when it is imported: the command line stays free of JAX until it must compile.
        for name, value in settings.items():
            os.environ[name.upper()] = str(value)
    return folder


def active_cache_dir() -> str | None:
    """The folder JAX keeps compiled programs in now, or None when its persistent cache is off."""
    if "jax" in sys.modules:
        import jax

        folder = jax.config.jax_compilation_cache_dir
    else:
        folder = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    return folder or None
