"""The private attributes of ``numpyro.infer.MCMC`` that :class:`~bicrl.samplers.chunked.ChunkedMCMC` uses.

:class:`~bicrl.samplers.chunked.ChunkedMCMC` subclasses NumPyro's ``MCMC`` so that MCMC's own
public readers work on its draws unchanged: ``get_samples``, ``get_extra_fields``,
``last_state``, ``post_warmup_state``, ``print_summary``, ``__getstate__`` and ArviZ's
``from_numpyro``. Those readers look at private attributes, and NumPyro has no public way to
set them or to learn which draws a run keeps, so the subclass must touch them. Every such
access is here and nowhere else, so that a NumPyro upgrade is checked in one file
(``tests/samplers/test_numpyro_internals.py`` fails, naming the attribute, when one is gone).

Checked against NumPyro :data:`CHECKED_NUMPYRO_VERSION`; ``pyproject.toml`` pins the minor
release (``numpyro>=0.22,<0.23``).
"""

from __future__ import annotations

__all__ = [
    "CHECKED_NUMPYRO_VERSION",
    "PRIVATE_ATTRIBUTES",
    "PRIVATE_KERNEL_ATTRIBUTES",
    "collected_field_names",
    "kernel_awaits_init",
    "prepare_for_init",
    "kept_step_range",
    "record_run_arguments",
    "refresh_kept_step_range",
    "release_draws",
    "store_draws",
    "stored_draws",
    "stored_last_state",
    "warmup_state",
]

CHECKED_NUMPYRO_VERSION = "0.22.0"

PRIVATE_ATTRIBUTES = (
    "_collection_params",  # {"lower", "upper", ...}: the steps a run keeps (set by _set_collection_params)
    "_set_collection_params",  # recomputes them after a run (warmup() changes them)
    "_warmup_state",  # the state warmup() left, from which the next run continues
    "_sample_field",  # the state's field holding the latent values ("z")
    "_default_fields",  # the fields always collected (the sample field, "diverging" for HMC)
    "_args",  # the model arguments of the last run (print_summary, from_numpyro read them)
    "_kwargs",
    "_last_state",  # what the public last_state returns
    "_states",  # {field: draws, chains first}: what get_samples(group_by_chain=True) reads
    "_states_flat",  # the same, chains merged: what get_samples() reads
)
"""Every private attribute of ``MCMC`` read or written through this module."""

PRIVATE_KERNEL_ATTRIBUTES = (
    "_sample_fn",  # None until init: NumPyro's HMC, NUTS, SA and Gibbs-type kernels (dropped by pickling)
)
"""The private attribute of NumPyro's kernels read (``MCMC.run`` reads it so) and reset through this module."""


def kernel_awaits_init(sampler) -> bool:
    """Whether a NumPyro kernel has not been set up by ``init`` (a new one, or one just unpickled).

    NumPyro's ``MCMC.run`` initialises such a kernel (and drops the fresh state) before it
    continues from a ``post_warmup_state``. A kernel without the attribute (an ensemble kernel,
    BarkerMH, bicrl's own) sets up nothing that ``sample`` needs, and is not initialised again.
    """
    return hasattr(sampler, "_sample_fn") and sampler._sample_fn is None


def prepare_for_init(sampler) -> None:
    """Undo the ``vmap`` an earlier ``init`` on a batch of keys put around an HMC kernel's step.

    NumPyro's ``HMC.init`` (NUTS too) with a batch of keys (vectorised chains) wraps
    ``_sample_fn`` in one more ``jax.vmap`` at every call, and a second such ``init`` leaves a
    step mapped twice, which fails when it is traced. NumPyro's ``MCMC`` rarely traces it again
    (its compiled loop is cached); :class:`~bicrl.samplers.chunked.ChunkedMCMC` compiles a new
    chunk for a new length (``warmup()`` after ``run()``), so before every ``init`` the wrapper
    is taken off (``jax.vmap`` keeps the mapped function as ``__wrapped__``): the step is then
    the one ``init`` wraps once.
    """
    from numpyro.infer import HMC

    inner = getattr(getattr(sampler, "_sample_fn", None), "__wrapped__", None)
    if isinstance(sampler, HMC) and inner is not None:
        sampler._sample_fn = inner


def kept_step_range(mcmc) -> tuple[int, int]:
    """``(first kept step, total steps)`` of the next ``run``, as NumPyro computed them."""
    return mcmc._collection_params["lower"], mcmc._collection_params["upper"]


def refresh_kept_step_range(mcmc) -> None:
    """Recompute the kept steps after a run, as NumPyro's own ``run`` ends."""
    mcmc._set_collection_params()


def warmup_state(mcmc):
    """The state ``warmup()`` left (the next run continues from it), or None."""
    return mcmc._warmup_state


def collected_field_names(mcmc) -> tuple[str, tuple[str, ...]]:
    """``(sample field, default fields)``: the state's latent-values field and the fields always collected."""
    return mcmc._sample_field, mcmc._default_fields


def record_run_arguments(mcmc, args: tuple, kwargs: dict) -> None:
    """Keep a run's model arguments where ``print_summary`` and ``arviz.from_numpyro`` look for them."""
    mcmc._args, mcmc._kwargs = args, kwargs


def release_draws(mcmc) -> None:
    """Drop the previous run's draws (so that they do not add to the next run's peak memory)."""
    mcmc._states = mcmc._states_flat = None


def store_draws(mcmc, last_state, states: dict | None, states_flat: dict | None) -> None:
    """Store a run's result where MCMC's public readers find it.

    Parameters
    ----------
    last_state
        The kernel's state after the last step (``last_state``).
    states, states_flat : dict or None
        ``{field: draws}`` with leading axes ``(chain, draw)``, and the same with the chains
        merged, ``(chain * draw,)`` (``get_samples(group_by_chain=True / False)``).
    """
    mcmc._last_state = last_state
    mcmc._states, mcmc._states_flat = states, states_flat


def stored_draws(mcmc) -> dict | None:
    """``{field: draws}`` of the last run, chains first, or None."""
    return mcmc._states


def stored_last_state(mcmc):
    """The state the last run ended in (what ``last_state`` returns)."""
    return mcmc._last_state
