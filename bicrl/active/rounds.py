"""One round of sampling for every experiment of an active-learning batch: Grid Walk batched, or a kernel by name.

``"gridwalk"`` runs every experiment's chains as the problems of one batch
(:func:`bicrl.samplers.batch.grid_walk_batch_sampler`; every round pads the data to the
final length, so all rounds share one compilation), without warm-up, as the paper's Figure 4
does. Any other registered kernel runs through
:func:`bicrl.samplers.registry.run_sampler`: one call per experiment with all its chains,
experiments one after the other. The kernel sees the data as pair counts of the MDP's
shape (:meth:`bicrl.model.problem.Problem.model_args`), so every call on one MDP runs
programs of the same shapes, compiled once per process and found again in JAX's
compilation cache by the later calls.

Either way a round gives, per experiment, a :class:`RoundDraws`; after round 0 each chain
starts from a draw of its own chain of the round before (:func:`starting_draws`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bicrl.analysis.convergence import Convergence, convergence
from bicrl.analysis.convert import mcmc_to_datatree, samples_to_datatree
from bicrl.model.bicrl_model import CONSTRAINTS_SITE
from bicrl.model.demonstrations import Demonstrations
from bicrl.model.problem import Problem
from bicrl.samplers.batch import grid_walk_batch_sampler
from bicrl.samplers.registry import run_sampler
from bicrl.samplers.run_settings import RunSettings

__all__ = ["GRID_WALK", "RoundDraws", "grid_walk_rounds", "kernel_rounds", "starting_draws"]

GRID_WALK = "gridwalk"
"""The registry's name of the kernel that runs batched over experiments (the paper's Figure 4)."""


class RoundDraws(NamedTuple):
    """One experiment's round: its chains' draws, statistics, MAP estimates and verdict.

    Attributes
    ----------
    samples : dict
        Site -> draws, leading dims (num_chains, num_samples).
    log_joint, accept_prob : ndarray, shape (num_chains, num_samples)
    conditional_probability : ndarray, shape (num_chains, num_samples, S), or None
        ``P(C_k = 1 | rest)`` at each draw, for a kernel that records it (``gibbs``).
    map_estimate : dict
        Site -> each chain's MAP estimate, leading dim num_chains.
    map_log_joint : ndarray, shape (num_chains,)
    verdict : Convergence or None
        The round's convergence verdict (None where it was not asked for: a stopped experiment).
    """

    samples: dict
    log_joint: np.ndarray
    accept_prob: np.ndarray
    conditional_probability: np.ndarray | None
    map_estimate: dict
    map_log_joint: np.ndarray
    verdict: Convergence | None


def starting_draws(samples: dict, rng_key) -> dict:
    """One draw of each chain's second half, picked with ``rng_key``: where that chain starts the next round.

    Each chain goes on from its own draws, so chains that sat in different modes stay apart
    and the next round's R-hat still shows it (a single MAP start would hide it); the second
    half keeps the transient of round 0's start out.

    Parameters
    ----------
    samples : dict
        Site -> draws of one experiment, leading dims (num_chains, num_samples).
    rng_key : jax.random key

    Returns
    -------
    dict
        Site -> one value per chain, leading dim num_chains.
    """
    n_chains, n_draws = np.shape(samples[CONSTRAINTS_SITE])[:2]
    picks = np.asarray(jax.random.randint(rng_key, (n_chains,), n_draws // 2, n_draws))
    return {name: np.asarray(value)[np.arange(n_chains), picks] for name, value in samples.items()}


def grid_walk_rounds(mdp, model_kwargs: dict, *, num_samples: int, num_chains: int, length: int, **settings):
    """A function that runs one round of Grid Walk for every experiment, all chains in one batch.

    Parameters
    ----------
    mdp : TabularMDP
    model_kwargs : dict
        ``beta`` and the priors (:meth:`~bicrl.model.problem.Problem.model_kwargs`).
    num_samples, num_chains : int
        Steps per chain (no warm-up) and chains per experiment.
    length : int
        The padded number of pairs of every round (the last round's), one compilation.
    **settings
        ``flip_ratio``, ``step_size``, ``init``, ``method`` of
        :func:`~bicrl.samplers.batch.grid_walk_batch_sampler` (those left out keep its defaults).

    Returns
    -------
    callable
        ``sample_round(keys, data, starts, judged) -> list of RoundDraws``: ``keys`` one
        sampler key per experiment (split into one per chain), ``data`` each experiment's
        Demonstrations, ``starts`` None (round 0) or each experiment's starting draws
        (:func:`starting_draws`), ``judged`` which experiments get a verdict. Every
        experiment is run (one compiled shape), stopped ones included.
    """
    sample = grid_walk_batch_sampler(mdp, num_samples=num_samples, **model_kwargs, **settings)

    def sample_round(keys: Sequence, data: Sequence[Demonstrations], starts, judged: Sequence[bool]) -> list:
        chain_keys = jnp.concatenate([jax.random.split(key, num_chains) for key in keys])
        chain_data = [demonstrations for demonstrations in data for _ in range(num_chains)]
        init_params = None if starts is None else _stack(starts)
        run = sample(chain_keys, chain_data, init_params=init_params, length=length)
        rounds = []
        for b, judge in enumerate(judged):
            chains = slice(b * num_chains, (b + 1) * num_chains)
            samples = {name: np.asarray(value[chains]) for name, value in run.samples.items()}
            log_joint = np.asarray(run.log_joint[chains])
            accept_prob = np.asarray(run.accept_prob[chains])
            verdict = None
            if judge:
                tree = samples_to_datatree(samples, {"lp": log_joint, "acceptance_rate": accept_prob})
                verdict = convergence(tree)
            rounds.append(
                RoundDraws(
                    samples=samples,
                    log_joint=log_joint,
                    accept_prob=accept_prob,
                    conditional_probability=None,
                    map_estimate={name: np.asarray(value[chains]) for name, value in run.map_estimate.items()},
                    map_log_joint=np.asarray(run.map_log_joint[chains]),
                    verdict=verdict,
                )
            )
        return rounds

    return sample_round


def kernel_rounds(
    sampler: str,
    problem: Problem,
    *,
    num_samples: int,
    num_chains: int,
    num_warmup: int,
    warm_start_warmup: int,
    **settings,
):
    """A function that runs one round of the registered kernel ``sampler`` for each experiment, one after another.

    Parameters
    ----------
    sampler : str
        A name of :data:`bicrl.samplers.registry.KERNELS` other than :data:`GRID_WALK`.
    problem : Problem
        One experiment's problem: its MDP and model arguments are every experiment's.
    num_samples, num_chains : int
        Kept draws per chain and chains per experiment.
    num_warmup : int
        Warm-up of round 0 (chains from the kernel's ``init``).
    warm_start_warmup : int
        Warm-up of the later rounds (chains from the previous round's draws).
    **settings
        The kernel's settings (:func:`~bicrl.samplers.registry.run_sampler`).

    Returns
    -------
    callable
        ``sample_round(keys, data, starts, judged) -> list of RoundDraws or None``, as for
        :func:`grid_walk_rounds`, except that an experiment not ``judged`` (stopped) is not
        run (None in its place). Each experiment's key gives the run's seed
        (``jax.random.bits``, uint32: every seed :class:`RunSettings` allows).
    """

    def sample_round(keys: Sequence, data: Sequence[Demonstrations], starts, judged: Sequence[bool]) -> list:
        rounds = []
        for b, judge in enumerate(judged):
            if not judge:
                rounds.append(None)
                continue
            seed = int(jax.random.bits(keys[b], (), jnp.uint32))
            warmup = num_warmup if starts is None else warm_start_warmup
            run_settings = RunSettings(num_samples, warmup, num_chains, seed)
            init_params = None if starts is None else _one_chain_squeezed(starts[b], num_chains)
            mcmc = run_sampler(
                sampler, problem._replace(demonstrations=data[b]), run_settings, init_params=init_params, **settings
            )
            rounds.append(_kernel_round(mcmc))
        return rounds

    return sample_round


def _kernel_round(mcmc) -> RoundDraws:
    """A finished run's :class:`RoundDraws`, its verdict from the tree ``bicrl infer`` would write."""
    tree = mcmc_to_datatree(mcmc)
    samples = {name: np.asarray(value) for name, value in mcmc.get_samples(group_by_chain=True).items()}
    extra = mcmc.get_extra_fields(group_by_chain=True)
    n_chains = samples[CONSTRAINTS_SITE].shape[0]
    last = mcmc.last_state.map_estimate
    conditional = extra.get("conditional_probability")
    return RoundDraws(
        samples=samples,
        log_joint=-np.asarray(extra["potential_energy"]),
        accept_prob=np.asarray(extra["accept_prob"]),
        conditional_probability=None if conditional is None else np.asarray(conditional),
        # A single chain's state has no chain dim; batched chains have one.
        map_estimate={
            name: np.asarray(value).reshape(n_chains, *samples[name].shape[2:]) for name, value in last.z.items()
        },
        map_log_joint=-np.asarray(last.potential_energy).reshape(n_chains),
        verdict=convergence(tree),
    )


def _one_chain_squeezed(start: dict, num_chains: int) -> dict:
    """Starting draws (site -> (chains, ...)) as ``init_params``: no chain dim for a single chain."""
    return {name: value[0] for name, value in start.items()} if num_chains == 1 else start


def _stack(starts: list) -> dict:
    """The experiments' starting draws (each site -> (chains, ...)) as one batch (site -> (B * chains, ...))."""
    return {name: np.concatenate([start[name] for start in starts]) for name in starts[0]}
