"""Running a kernel on the BICRL model through :class:`numpyro.infer.MCMC`."""

from __future__ import annotations

import jax

from bicrl.model.bicrl_model import bicrl_model
from bicrl.model.problem import Problem
from bicrl.samplers.chunked import ChunkedMCMC
from bicrl.samplers.grid_walk import GridWalk
from bicrl.samplers.hooks import RunHooks
from bicrl.samplers.run_settings import RunSettings

__all__ = ["EXTRA_FIELDS", "run_grid_walk", "run_kernel"]

EXTRA_FIELDS = ("potential_energy", "accept_prob")


def run_kernel(
    kernel,
    problem: Problem,
    run_settings: RunSettings,
    *,
    chain_method="vectorized",
    init_params: dict | None = None,
    progress_bar: bool = False,
    extra_fields=EXTRA_FIELDS,
    chunk_size: int | None = None,
    hooks: RunHooks | None = None,
) -> ChunkedMCMC:
    """Sample the BICRL posterior of ``problem`` with any NumPyro kernel.

    The problem and the settings were validated when they were made
    (:func:`~bicrl.model.problem.make_problem`, :func:`~bicrl.samplers.run_settings.make_run_settings`):
    nothing is validated again here.

    Parameters
    ----------
    kernel : numpyro.infer.mcmc.MCMCKernel
        Built on :func:`~bicrl.model.bicrl_model` (for example :class:`GridWalk`).
    problem : Problem
        The MDP, the demonstrations, ``beta`` and the priors.
    run_settings : RunSettings
        Kept draws (required here), warm-up (None: 0, a kernel outside the registry has
        no default), chains and the seed of ``jax.random.key``.
    chain_method : {"vectorized", "parallel", "sequential"} or callable
        How NumPyro runs several chains (``jax.vmap`` for Gibbs-type kernels).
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
        If ``run_settings.num_samples`` is None (a default only a registered kernel has:
        :func:`~bicrl.samplers.registry.run_sampler` fills it in).
    """
    if run_settings.num_samples is None:
        raise ValueError(
            "run_settings: num_samples is None, the default of a registered kernel: give a number, "
            "or run the kernel by name with bicrl.samplers.registry.run_sampler"
        )
    run_settings = run_settings.with_defaults(num_samples=run_settings.num_samples, num_warmup=0)
    mcmc = ChunkedMCMC(
        kernel,
        num_warmup=run_settings.num_warmup,
        num_samples=run_settings.num_samples,
        num_chains=run_settings.num_chains,
        chain_method=chain_method,
        progress_bar=progress_bar,
        chunk_size=chunk_size,
    )
    if hooks is not None:
        hooks.attach(mcmc)
    mcmc.run(
        jax.random.key(run_settings.seed),
        *problem.model_args(),
        extra_fields=tuple(extra_fields),
        init_params=init_params,
        **problem.model_kwargs(),
    )
    return mcmc


def run_grid_walk(
    problem: Problem,
    run_settings: RunSettings,
    *,
    flip_ratio: float = 20.0,
    step_size: float = 1.0,
    init: str = "all_off",
    init_params: dict | None = None,
    progress_bar: bool = False,
) -> ChunkedMCMC:
    """Sample the BICRL posterior with :class:`GridWalk` (see :func:`run_kernel`).

    Parameters
    ----------
    problem : Problem
    run_settings : RunSettings
        None draws or warm-up: Grid Walk's defaults in :data:`~bicrl.samplers.registry.KERNELS`
        (4000 draws, no warm-up).
    flip_ratio, step_size, init
        Kernel settings (see :class:`GridWalk`); the rest as in :func:`run_kernel`.

    Returns
    -------
    ChunkedMCMC
        After ``run``, with extra fields ``potential_energy`` and ``accept_prob``.

    Examples
    --------
    >>> problem = make_problem(env.mdp, demos, beta=1.0)  # doctest: +SKIP
    >>> mcmc = run_grid_walk(problem, make_run_settings(num_samples=4000, seed=1))  # doctest: +SKIP
    """
    from bicrl.samplers.registry import kernel_run_settings

    kernel = GridWalk(bicrl_model, flip_ratio=flip_ratio, step_size=step_size, init=init)
    return run_kernel(
        kernel,
        problem,
        kernel_run_settings("gridwalk", run_settings),
        init_params=init_params,
        progress_bar=progress_bar,
    )
