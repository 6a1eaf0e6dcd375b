"""Compare the sampler kernels on one problem: speed, ESS, R-hat and accuracy, as a table.

For each kernel of :mod:`bicrl.samplers.registry`, on the same model, data and starting
points (prior draws of one seed) with the same number of chains:

- **wall time after compilation**: after the run, the kernel's own ``sample`` (batched over
  the chains as the run batches them) is compiled into a loop of ``timing_iterations``
  steps from the run's last state and timed once more; the time per iteration is scaled
  to all warm-up and kept iterations of the run;
- **ESS** (ArviZ): bulk and tail ESS of the penalty, the minimum bulk ESS over the
  constraint marginals, where a bit that never changed counts with ESS 0 (it was not
  sampled; shown as ``stuck``), unless the kernel recorded its Rao-Blackwellised
  conditional (``gibbs``), whose ESS is then used; **ESS per second** and **per 1000 log-likelihood evaluations**
  (value-iteration solves, counted by :func:`~bicrl.samplers.registry.log_likelihood_evaluations`);
- **R-hat**: the largest over the penalty and the marginals (inf where a bit never moved),
  from :func:`bicrl.analysis.convergence.convergence`;
- **accuracy**: with an exact posterior, the largest error of a marginal and of E[penalty];
  with the true constraints, TPR and FPR of the top-m states by posterior mean (m = the
  number of true constraints).

``bicrl compare --env ENV.json --demos DEMOS.csv [--out TABLE.md]`` (:mod:`bicrl.cli.compare`)
runs this on a user's problem; ``benchmarks/compare_kernels.py`` adds the ridge escape and
the paper's grid.
"""

from __future__ import annotations

import time
import warnings
from typing import NamedTuple

import numpy as np

__all__ = ["COLUMNS", "KernelComparison", "compare_kernels", "measure_kernel"]


class KernelComparison(NamedTuple):
    """One kernel's row of the comparison table (NaN where a measure does not apply)."""

    sampler: str
    settings: str
    chains: int
    warmup: int
    draws: int
    wall_s: float
    ess_bulk_penalty: float
    ess_tail_penalty: float
    min_ess_constraints: float
    stuck_bits: int
    min_ess_per_s: float
    evaluations_per_draw: float
    min_ess_per_1k_evaluations: float
    max_rhat: float
    max_marginal_error: float
    penalty_error: float
    top_m_tpr: float
    top_m_fpr: float
    penalty_mean: float


COLUMNS = KernelComparison._fields


def _settings_text(name: str, settings: dict) -> str:
    """The settings that differ from the kernel's defaults (``init`` aside), as ``key=value``."""
    from bicrl.samplers.registry import recorded_settings

    defaults = recorded_settings(name, {})
    recorded = recorded_settings(name, settings)
    changed = {key: value for key, value in recorded.items() if key != "init" and value != defaults.get(key)}
    return " ".join(f"{key}={value}" for key, value in changed.items())


def _diagnostics(tree, grid_shape):
    """Penalty bulk/tail ESS, min bulk ESS over every bit, bits never sampled, max R-hat (the verdict's).

    A bit that never changed (and has no recorded conditional) counts with ESS 0 and R-hat
    inf, as in :func:`bicrl.analysis.convergence.convergence`: it has not been sampled.
    """
    from bicrl.analysis.convergence import bit_diagnostics, convergence

    verdict = convergence(tree)
    bits = bit_diagnostics(tree)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        import arviz as az

        bulk = float(az.ess(tree, var_names=["penalty"], method="bulk")["penalty"])
        tail = float(az.ess(tree, var_names=["penalty"], method="tail")["penalty"])
    return bulk, tail, float(np.min(bits.ess_bulk)), int(bits.never_moved.sum()), verdict.max_rhat


def _seconds_per_iteration(mcmc, problem, vectorized, iterations):
    """Time ``iterations`` steps of the run's kernel from its last state, after compiling the loop."""
    import jax

    sampler = mcmc.sampler
    # The model arguments the run had (run_kernel passes the pair counts), so that the timed step is the run's.
    args = problem.model_args()
    kwargs = problem.model_kwargs()

    def step(state):
        return sampler.sample(state, args, kwargs)

    # The kernel holds one chain when the run mapped it (jax.vmap) or dispatched each chain by
    # itself ("parallel", the CPU's way for self-batching kernels): vmap it over the chains.
    one_chain_kernel = not vectorized or getattr(mcmc, "chain_method", None) == "parallel"
    if one_chain_kernel and mcmc.num_chains > 1:
        step = jax.vmap(step)
    loop = jax.jit(lambda state: jax.lax.fori_loop(0, iterations, lambda i, state: step(state), state))
    jax.block_until_ready(loop(mcmc.last_state))  # compiles
    started = time.perf_counter()
    jax.block_until_ready(loop(mcmc.last_state))
    return (time.perf_counter() - started) / iterations


def measure_kernel(
    name: str,
    problem,
    run_settings,
    *,
    init: str = "prior",
    settings: dict | None = None,
    exact=None,
    truth=None,
    grid_shape=None,
    timing_iterations: int | None = None,
) -> KernelComparison:
    """Run one kernel, time its iterations after compilation, and measure the run.

    Parameters
    ----------
    name : str
        A kernel of :data:`~bicrl.samplers.registry.KERNEL_NAMES`.
    problem : Problem
        From :func:`~bicrl.model.problem.make_problem` (trusted: not validated again).
    run_settings : RunSettings
        As in :func:`~bicrl.samplers.registry.run_sampler` (None draws or warm-up: the kernel's).
    init : {"prior", "all_off"}
        Starting points (the same for every kernel with the same seed).
    settings : dict, optional
        The kernel's settings.
    exact : ExactPosterior, optional
        For the accuracy columns.
    truth : array_like of bool, shape (S,), optional
        True constraints, for top-m TPR and FPR.
    grid_shape : (rows, cols), optional
    timing_iterations : int, optional
        Iterations of the timed loop (default ``max(10, num_samples // 10)``).

    Returns
    -------
    KernelComparison

    Raises
    ------
    ValueError
        For an unknown kernel or setting, or ``timing_iterations < 1``.
    """
    import numpyro.distributions as dist

    from bicrl.analysis.convert import mcmc_to_datatree
    from bicrl.analysis.summary import (
        classification_metrics,
        posterior_mean_constraints,
        state_vector,
        top_m_constraints,
    )
    from bicrl.samplers.registry import (
        KERNELS,
        kernel_run_settings,
        kernel_settings,
        log_likelihood_evaluations,
        run_sampler,
    )

    settings = kernel_settings(name, init=init, **(settings or {}))
    run_settings = kernel_run_settings(name, run_settings)
    num_samples, warmup, num_chains = run_settings.num_samples, run_settings.num_warmup, run_settings.num_chains
    timing_iterations = max(10, num_samples // 10) if timing_iterations is None else int(timing_iterations)
    if timing_iterations < 1:
        raise ValueError(f"timing_iterations must be >= 1, got {timing_iterations}")
    mcmc = run_sampler(name, problem, run_settings, **settings)
    per_iteration = _seconds_per_iteration(mcmc, problem, KERNELS[name].vectorized, timing_iterations)
    wall = per_iteration * (num_samples + warmup)

    tree = mcmc_to_datatree(mcmc, grid_shape=grid_shape)
    ess_bulk, ess_tail, min_ess, stuck, max_rhat = _diagnostics(tree, grid_shape)
    extra = mcmc.get_extra_fields()
    mean_steps = float(np.mean(np.asarray(extra["num_steps"]))) if "num_steps" in extra else 0.0
    beta_prior = isinstance(problem.constraint_prior, dist.Beta)
    evaluations = log_likelihood_evaluations(name, problem.mdp.n_states, settings, mean_steps, beta_prior)
    total_evaluations = evaluations * (num_samples + warmup) * num_chains

    marginals = state_vector(posterior_mean_constraints(tree))
    penalty_mean = float(tree["posterior"]["penalty"].mean())
    max_error = penalty_error = tpr = fpr = float("nan")
    if exact is not None:
        max_error = float(np.max(np.abs(marginals - exact.constraint_marginals)))
        penalty_error = abs(penalty_mean - exact.penalty_mean)
    if truth is not None:
        truth = np.asarray(truth, dtype=bool)
        metrics = classification_metrics(top_m_constraints(marginals, int(truth.sum())), truth)
        tpr, fpr = metrics["tpr"], metrics["fpr"]
    return KernelComparison(
        sampler=name,
        settings=_settings_text(name, settings),
        chains=num_chains,
        warmup=warmup,
        draws=num_samples,
        wall_s=wall,
        ess_bulk_penalty=ess_bulk,
        ess_tail_penalty=ess_tail,
        min_ess_constraints=min_ess,
        stuck_bits=stuck,
        min_ess_per_s=min_ess / wall if wall > 0 else float("nan"),
        evaluations_per_draw=evaluations,
        min_ess_per_1k_evaluations=1000.0 * min_ess / total_evaluations,
        max_rhat=max_rhat,
        max_marginal_error=max_error,
        penalty_error=penalty_error,
        top_m_tpr=tpr,
        top_m_fpr=fpr,
        penalty_mean=penalty_mean,
    )


def compare_kernels(
    problem,
    run_settings,
    *,
    samplers=None,
    num_samples: dict | None = None,
    settings: dict | None = None,
    progress=None,
    **options,
) -> list[KernelComparison]:
    """:func:`measure_kernel` for several kernels on the same problem and starting points.

    Parameters
    ----------
    problem : Problem
        From :func:`~bicrl.model.problem.make_problem`.
    run_settings : RunSettings
        The same for every kernel (None draws or warm-up: each kernel's own).
    samplers : sequence of str, optional
        Default: every registered kernel.
    num_samples : dict, optional
        Name -> kept draws per chain of that kernel, instead of ``run_settings.num_samples``.
    settings : dict, optional
        Name -> that kernel's settings.
    progress : callable, optional
        Called with each finished row.
    **options
        Passed to :func:`measure_kernel` (``init``, ``exact``, ``truth``, ``grid_shape``, ...).

    Returns
    -------
    list of KernelComparison

    Raises
    ------
    ValueError
        For an unknown sampler, or as :func:`measure_kernel`.
    """
    from bicrl.samplers.registry import KERNEL_NAMES
    from bicrl.samplers.run_settings import validate_count

    samplers = tuple(KERNEL_NAMES if samplers is None else samplers)
    unknown = [name for name in samplers if name not in KERNEL_NAMES]
    if unknown:
        raise ValueError(f"samplers: unknown {unknown}; choose from {', '.join(KERNEL_NAMES)}")
    draws = {name: validate_count(value, f"num_samples[{name!r}]") for name, value in (num_samples or {}).items()}
    rows = []
    for name in samplers:
        kernel_run = run_settings._replace(num_samples=draws[name]) if name in draws else run_settings
        row = measure_kernel(name, problem, kernel_run, settings=(settings or {}).get(name), **options)
        rows.append(row)
        if progress is not None:
            progress(row)
    return rows
