"""How long and how many chains to sample, and from which seed: :class:`RunSettings`, validated once.

:func:`make_run_settings` validates on the host; the run functions
(:func:`~bicrl.samplers.run.run_kernel`, :func:`~bicrl.samplers.registry.run_sampler`,
:func:`~bicrl.compare.measure_kernel`, :func:`~bicrl.active.active_learning`) take the
result and trust it. ``None`` draws or warm-up mean the kernel's own defaults, which live
once, in :data:`bicrl.samplers.registry.KERNELS` (:func:`~bicrl.samplers.registry.kernel_run_settings`).

This module imports neither JAX nor any kernel: the command line reads :data:`MAX_SEED` here.

>>> make_run_settings(num_samples=100, seed=3)
RunSettings(num_samples=100, num_warmup=None, num_chains=1, seed=3)
>>> make_run_settings(num_samples=100).with_defaults(num_samples=4000, num_warmup=200)
RunSettings(num_samples=100, num_warmup=200, num_chains=1, seed=0)
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["MAX_SEED", "RunSettings", "make_run_settings", "validate_count", "validate_seed"]

MAX_SEED = 2**32 - 1
"""Largest seed: ``jax.random.key`` silently truncates larger ones (and overflows beyond 2**63)."""


class RunSettings(NamedTuple):
    """Draws, warm-up, chains and seed of a run; built by :func:`make_run_settings`.

    Attributes
    ----------
    num_samples : int or None
        Kept draws per chain (>= 1); None for the kernel's default.
    num_warmup : int or None
        Discarded draws per chain before them (>= 0); None for the kernel's default.
    num_chains : int
        Chains (>= 1).
    seed : int
        Seed of ``jax.random.key``, in ``[0, MAX_SEED]``: the same seed gives the same draws.
    """

    num_samples: int | None
    num_warmup: int | None
    num_chains: int
    seed: int

    def with_defaults(self, *, num_samples: int, num_warmup: int) -> RunSettings:
        """These settings with ``None`` draws or warm-up replaced by the given (a kernel's) defaults."""
        return self._replace(
            num_samples=num_samples if self.num_samples is None else self.num_samples,
            num_warmup=num_warmup if self.num_warmup is None else self.num_warmup,
        )


def validate_count(value, name: str, minimum: int = 1, maximum: int | None = None) -> int:
    """``value`` as an int, checked: an integer (not a bool) in ``[minimum, maximum]``.

    Raises
    ------
    ValueError
        ``"<name> must be an integer >= <minimum>, got <value>"`` (``in [minimum, maximum]``
        when above ``maximum``).
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r:.80}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be an integer in [{minimum}, {maximum}], got {value!r:.80}")
    return int(value)


def validate_seed(seed, name: str = "seed") -> int:
    """``seed`` as an int in ``[0, MAX_SEED]``, the seeds ``jax.random.key`` keeps whole.

    Raises
    ------
    ValueError
        Naming ``name`` (see :func:`validate_count`).
    """
    return validate_count(seed, name, minimum=0, maximum=MAX_SEED)


def make_run_settings(
    *, num_samples: int | None = None, num_warmup: int | None = None, num_chains: int = 1, seed: int = 0
) -> RunSettings:
    """Validated :class:`RunSettings`.

    Parameters
    ----------
    num_samples : int, optional
        Kept draws per chain, >= 1. Default: the kernel's (``KernelSpec.default_samples``).
    num_warmup : int, optional
        Discarded draws per chain, >= 0. Default: the kernel's (``KernelSpec.default_warmup``;
        0 for a kernel outside the registry).
    num_chains : int
        >= 1.
    seed : int
        In ``[0, MAX_SEED]``.

    Returns
    -------
    RunSettings

    Raises
    ------
    ValueError
        Naming the argument, for a value that is not an integer (a bool is not) or is out of range.
    """
    return RunSettings(
        num_samples=None if num_samples is None else validate_count(num_samples, "num_samples"),
        num_warmup=None if num_warmup is None else validate_count(num_warmup, "num_warmup", minimum=0),
        num_chains=validate_count(num_chains, "num_chains"),
        seed=validate_seed(seed),
    )
