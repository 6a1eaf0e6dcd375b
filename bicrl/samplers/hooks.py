"""Run hooks: checkpointing, resuming and progress for a :class:`~bicrl.samplers.chunked.ChunkedMCMC` built by a callee.

A command-line driver calls a sampler's run function (:func:`bicrl.samplers.run.run_kernel`
and the registry's ``run_sampler`` build their own MCMC) and still needs that MCMC's
chunks: to save checkpoints, to resume one, to show progress, and to save what it has
after Ctrl-C. It passes a :class:`RunHooks` to the run function (``hooks=``), which hands
it down to where the MCMC is built; :meth:`RunHooks.attach` applies it there and records
the MCMC, so that the driver holds it even when the run is interrupted.
"""

from __future__ import annotations

__all__ = ["RunHooks"]


class RunHooks:
    """What a run function applies to the :class:`~bicrl.samplers.chunked.ChunkedMCMC` it builds.

    Parameters
    ----------
    chunk_size : int, optional
        Kernel steps per chunk (the draws do not depend on it); None keeps the MCMC's.
    chunk_callback : callable, optional
        Called as ``chunk_callback(progress: ChunkProgress)`` after every chunk; None keeps the MCMC's.
    resume : ChunkProgress, optional
        A checkpoint to continue: taken (and cleared) by the first MCMC attached.
    progress_bar : bool, optional
        None keeps the MCMC's.

    Attributes
    ----------
    mcmc : ChunkedMCMC or None
        The MCMC attached last, also when its run was interrupted.
    """

    def __init__(self, chunk_size=None, chunk_callback=None, resume=None, progress_bar=None):
        self.chunk_size = chunk_size
        self.chunk_callback = chunk_callback
        self.resume = resume
        self.progress_bar = progress_bar
        self.mcmc = None

    def attach(self, mcmc) -> None:
        """Apply the hooks to ``mcmc`` (a :class:`~bicrl.samplers.chunked.ChunkedMCMC`) before its ``run``."""
        self.mcmc = mcmc
        mcmc.chunk_size = self.chunk_size or mcmc.chunk_size
        mcmc.chunk_callback = self.chunk_callback or mcmc.chunk_callback
        if self.progress_bar is not None:
            mcmc.progress_bar = self.progress_bar
        if self.resume is not None:
            mcmc.resume_from(self.resume)
            self.resume = None
