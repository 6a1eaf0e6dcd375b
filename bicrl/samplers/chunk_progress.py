"""Where a chunked run stands between chunks: what a checkpoint holds, and how often a run reports.

Apart from :class:`~bicrl.samplers.chunked.ChunkedMCMC` so that the checkpoint files
(:mod:`bicrl.checkpoint_file`) can name it without importing NumPyro's MCMC.
"""

from __future__ import annotations

from typing import Any, NamedTuple

__all__ = ["ChunkProgress", "DEFAULT_PROGRESS_UPDATES"]

DEFAULT_PROGRESS_UPDATES = 10
"""Chunks per run when no ``chunk_size`` is given (the progress bar's resolution)."""


class ChunkProgress(NamedTuple):
    """Where a chunked run stands after a chunk (what a checkpoint holds).

    Attributes
    ----------
    steps_done : int
        Kernel steps done since the start of the run (warm-up included).
    total_steps : int
        Kernel steps the run will do.
    first_kept_step : int
        Steps before this one are discarded (warm-up).
    state
        The kernel state after ``steps_done`` steps (leading chain dimension with several chains).
    draws : dict
        Collected field -> array of shape ``(num_chains, kept_draws, ...)``, host (numpy) arrays.
    """

    steps_done: int
    total_steps: int
    first_kept_step: int
    state: Any
    draws: dict
