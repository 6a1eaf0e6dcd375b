"""Running a kernel on the BICRL model through :class:`numpyro.infer.MCMC`."""

from __future__ import annotations

import jax
import numpy as np

from bicrl.model.bicrl_model import bicrl_model
from bicrl.model.demonstrations import Demonstrations, validate_demonstrations
from bicrl.model.likelihood import pair_counts, validate_beta
from bicrl.model.mdp import TabularMDP
from bicrl.model.priors import validate_constraint_prior, validate_penalty_prior
from bicrl.samplers.chunked import ChunkedMCMC
from bicrl.samplers.grid_walk import GridWalk
from bicrl.samplers.hooks import RunHooks

__all__ = ["run_grid_walk", "run_kernel", "model_keyword_arguments", "EXTRA_FIELDS"]

EXTRA_FIELDS = ("potential_energy", "accept_prob")


MAX_SEED = 2**32 - 1
"""Largest seed: ``jax.random.key`` silently truncates larger ones (and overflows beyond 2**63)."""


def _positive_int(value, name: str, minimum: int = 1, maximum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r:.80}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be an integer in [{minimum}, {maximum}], got {value!r:.80}")
    return int(value)


def model_keyword_arguments(beta: float = 1.0, penalty_prior=None, constraint_prior=None) -> dict:
    """Validated keyword arguments of :func:`~bicrl.model.bicrl_model` (``beta`` and the priors).

    Raises
    ------
    ValueError
        Naming the argument.
    """
    model_kwargs = {"beta": validate_beta(beta)}
    if penalty_prior is not None:
        model_kwargs["penalty_prior"] = validate_penalty_prior(penalty_prior)
    if constraint_prior is not None:
        model_kwargs["constraint_prior"] = validate_constraint_prior(constraint_prior)
    return model_kwargs


def run_kernel(
    kernel,
    mdp: TabularMDP,
    demonstrations: Demonstrations,
    *,
    seed: int = 0,
    num_samples: int = 4000,
    num_warmup: int = 0,
    num_chains: int = 1,
    chain_method="vectorized",
    beta: float = 1.0,
    penalty_prior=None,
    constraint_prior=None,
    init_params: dict | None = None,
    progress_bar: bool = False,
    extra_fields=EXTRA_FIELDS,
    chunk_size: int | None = None,
    hooks: RunHooks | None = None,
) -> ChunkedMCMC:
    """Validate the inputs on the host, then sample the BICRL posterior with any NumPyro kernel.

    Parameters
    ----------
    kernel : numpyro.infer.mcmc.MCMCKernel
        Built on :func:`~bicrl.model.bicrl_model` (for example :class:`GridWalk`).
    mdp : TabularMDP
    demonstrations : Demonstrations
    seed : int
        Seed of ``jax.random.key``; the same seed gives the same draws.
    num_samples, num_warmup, num_chains : int
        Kept draws per chain, discarded draws before them, chains.
    chain_method : {"vectorized", "parallel", "sequential"} or callable
        How NumPyro runs several chains (``jax.vmap`` for Gibbs-type kernels).
    beta, penalty_prior, constraint_prior
        Model arguments (see :func:`~bicrl.model.bicrl_model`).
    init_params : dict, optional
        Explicit starting values (leading chain dimension when ``num_chains > 1``).
    progress_bar : bool
    extra_fields : tuple of str
        State fields to collect beside the draws.
    chunk_size : int, optional
        Kernel steps per jitted chunk (see :class:`~bicrl.samplers.chunked.ChunkedMCMC`);
        the draws do not depend on it.
    hooks : RunHooks, optional
        Checkpoints, resumption and progress of the caller, attached to the MCMC before it
        runs (:meth:`~bicrl.samplers.hooks.RunHooks.attach`); its ``mcmc`` is then this run's,
        also after Ctrl-C.

    Returns
    -------
    ChunkedMCMC
        A :class:`numpyro.infer.MCMC` after ``run``.

    Raises
    ------
    ValueError
        Naming the argument, before anything is compiled.
    """
    demonstrations = validate_demonstrations(demonstrations, mdp)
    num_samples = _positive_int(num_samples, "num_samples")
    num_warmup = _positive_int(num_warmup, "num_warmup", minimum=0)
    num_chains = _positive_int(num_chains, "num_chains")
    seed = _positive_int(seed, "seed", minimum=0, maximum=MAX_SEED)
    model_kwargs = model_keyword_arguments(beta, penalty_prior, constraint_prior)
    mcmc = ChunkedMCMC(
        kernel,
        num_warmup=num_warmup,
        num_samples=num_samples,
        num_chains=num_chains,
        chain_method=chain_method,
        progress_bar=progress_bar,
        chunk_size=chunk_size,
    )
    if hooks is not None:
        hooks.attach(mcmc)
    mcmc.run(
        jax.random.key(seed),
        mdp,
        # The counts are all the likelihood uses, and their shape is the MDP's: one compiled
        # program (and one persistent-cache entry) serves every data set on this MDP.
        pair_counts(demonstrations, mdp.n_states, mdp.n_actions, mdp.rewards.dtype),
        extra_fields=tuple(extra_fields),
        init_params=init_params,
        **model_kwargs,
    )
    return mcmc


def run_grid_walk(
    mdp: TabularMDP,
    demonstrations: Demonstrations,
    *,
    seed: int = 0,
    num_samples: int = 4000,
    num_warmup: int = 0,
    num_chains: int = 1,
    beta: float = 1.0,
    penalty_prior=None,
    constraint_prior=None,
    flip_ratio: float = 20.0,
    step_size: float = 1.0,
    init: str = "all_off",
    init_params: dict | None = None,
    progress_bar: bool = False,
) -> ChunkedMCMC:
    """Sample the BICRL posterior with :class:`GridWalk` (see :func:`run_kernel`).

    Parameters
    ----------
    flip_ratio, step_size, init
        Kernel settings (see :class:`GridWalk`); the rest as in :func:`run_kernel`.

    Returns
    -------
    ChunkedMCMC
        After ``run``, with extra fields ``potential_energy`` and ``accept_prob``.
    """
    kernel = GridWalk(bicrl_model, flip_ratio=flip_ratio, step_size=step_size, init=init)
    return run_kernel(
        kernel,
        mdp,
        demonstrations,
        seed=seed,
        num_samples=num_samples,
        num_warmup=num_warmup,
        num_chains=num_chains,
        beta=beta,
        penalty_prior=penalty_prior,
        constraint_prior=constraint_prior,
        init_params=init_params,
        progress_bar=progress_bar,
    )
