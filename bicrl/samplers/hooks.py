"""Run hooks: checkpointing, resuming and progress for a :class:`~bicrl.samplers.chunked.ChunkedMCMC` built by a callee.

A command-line driver calls a sampler's run function (:func:`bicrl.samplers.run.run_kernel`
and the registry's ``run_sampler`` build their own MCMC) and still needs that MCMC's
chunks: to save checkpoints, to resume one, to show progress, and to save what it has
after Ctrl-C. Rather than thread these through every run function's signature, the driver
sets them in a context variable for the duration of a block (:func:`run_hooks`), and every
``ChunkedMCMC.run`` inside the block reads them (:func:`current_run_hooks`).
"""

from __future__ import annotations

import contextlib
import contextvars

__all__ = ["RunHooks", "current_run_hooks", "run_hooks"]


class RunHooks:
    """What :func:`run_hooks` applies to every :class:`~bicrl.samplers.chunked.ChunkedMCMC` run inside it.

    Attributes
    ----------
    chunk_size : int or None
    chunk_callback : callable or None
        Called as ``chunk_callback(progress: ChunkProgress)`` after every chunk.
    resume : ChunkProgress or None
        Taken (and cleared) by the first run in the block.
    progress_bar : bool or None
    mcmc : ChunkedMCMC or None
        The MCMC that ran last inside the block, also when it was interrupted.
    """

    def __init__(self, chunk_size=None, chunk_callback=None, resume=None, progress_bar=None):
        self.chunk_size = chunk_size
        self.chunk_callback = chunk_callback
        self.resume = resume
        self.progress_bar = progress_bar
        self.mcmc = None  # the ChunkedMCMC that ran last inside the block


_RUN_HOOKS: contextvars.ContextVar[RunHooks | None] = contextvars.ContextVar("bicrl_run_hooks", default=None)


def current_run_hooks() -> RunHooks | None:
    """The hooks of the innermost :func:`run_hooks` block, or None outside one."""
    return _RUN_HOOKS.get()


@contextlib.contextmanager
def run_hooks(chunk_size=None, chunk_callback=None, resume=None, progress_bar=None):
    """Checkpointing, resuming and progress for runs made by code that builds its own MCMC.

    A command-line driver calls a sampler's run function (which builds a
    :class:`~bicrl.samplers.chunked.ChunkedMCMC`, as :func:`bicrl.samplers.run.run_kernel`
    does) inside this block; each such run takes ``chunk_size``, ``chunk_callback`` and
    ``progress_bar`` (where not None) and the first one resumes from ``resume`` (a
    :class:`~bicrl.samplers.chunked.ChunkProgress`). The hooks object is yielded; its
    ``mcmc`` attribute is the last run's MCMC, also when the run was interrupted, so that
    the driver can save what it has.
    """
    hooks = RunHooks(chunk_size, chunk_callback, resume, progress_bar)
    token = _RUN_HOOKS.set(hooks)
    try:
        yield hooks
    finally:
        _RUN_HOOKS.reset(token)
