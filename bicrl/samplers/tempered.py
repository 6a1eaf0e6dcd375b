"""Replica exchange (parallel tempering) over likelihood temperatures, each replica moved by Grid Walk.

Replica ``k`` targets the tempered posterior

    pi_k(C, r_p) ∝ p(C, r_p) * p(D | C, r_p)^{t_k},      1 = t_0 > t_1 > ... > t_K >= 0,

so that ``t_0 = 1`` is the posterior and ``t_K = 0`` (the default) the prior, which mixes
freely. Every step moves each replica with one Grid-Walk step on its own target (a bit
flip with probability ``flip_ratio / (flip_ratio + 1)``, otherwise a Gaussian penalty
move; Metropolis ratio ``Δ log prior + t_k Δ log likelihood``), then proposes to swap
the states of adjacent replicas ``(k, k + 1)``; the exact acceptance probability of a
swap is

    min(1, exp((t_k - t_{k+1}) * (L_{k+1} - L_k)))         (L = log-likelihood),

as the priors cancel. Swaps alternate between the even and the odd pairs from step to
step (the deterministic even-odd scheme of Syed et al. 2021, "Non-reversible parallel
tempering"), which moves states along the ladder faster than random pairs. Only the
``t = 1`` replica is kept: its states are the samples (``z``), and its log joint is the
``potential_energy`` NumPyro collects.

The likelihood and the prior come separately from the unchanged model's trace
(:func:`~bicrl.samplers.density.split_log_density`). Each replica carries its value
function, so its solves are warm-started like Grid Walk's; all replicas of all chains are
solved in one flat vmapped batch.

This targets the ridge (a penalty near the nominal reward with many bits on, see
:mod:`bicrl.samplers.initialization`), where a single-site kernel started from the prior
stays for thousands of steps: at low temperature the bits and the penalty move freely, and
swaps carry them up.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bicrl.model.bicrl_model import CONSTRAINT_PROBABILITY_SITE, CONSTRAINTS_SITE, PENALTY_SITE, bicrl_model
from bicrl.samplers.chain_batched import ChainBatchedKernel
from bicrl.samplers.density import conjugate_probability, propose_penalty, validate_penalty_jump
from bicrl.samplers.metropolis import (
    MapEstimate,
    MoveStats,
    draw_is_flip,
    flip_or_penalty,
    mean_accept_prob_of_stats,
    metropolis_accept,
    select,
    start_move_stats,
    update_map,
    update_move_stats,
)

__all__ = [
    "ReplicaExchange",
    "SwapStats",
    "TemperedState",
    "DEFAULT_TEMPERATURES",
    "swap_log_acceptance",
    "swap_permutation",
    "validate_temperatures",
]

DEFAULT_TEMPERATURES = (1.0, 0.3, 0.1, 0.0)


class SwapStats(NamedTuple):
    """Swap counters of :class:`ReplicaExchange`, per adjacent pair ``(k, k + 1)``.

    Attributes
    ----------
    proposals, accepts : Array, shape (K,), int32
    """

    proposals: jnp.ndarray
    accepts: jnp.ndarray


class TemperedState(NamedTuple):
    # The fields' order gives the order of the leaves a checkpoint stores (bicrl.checkpoint):
    # the nested counters and MAP take the places their flat fields had (the move counters
    # start with mean_accept_prob, where the flat field was).
    i: jnp.ndarray
    z: dict
    potential_energy: jnp.ndarray
    accept_prob: jnp.ndarray
    stats: MoveStats
    replica_z: dict
    replica_log_prior: jnp.ndarray
    replica_log_likelihood: jnp.ndarray
    replica_values: jnp.ndarray
    swaps: SwapStats
    map_estimate: MapEstimate
    rng_key: jnp.ndarray

    mean_accept_prob = mean_accept_prob_of_stats


TemperedState.__doc__ = """State of :class:`ReplicaExchange` (K + 1 replicas).

 - **i** - iteration (0 at the start); its parity picks the pairs offered a swap.
 - **z** - latent values of the ``t = 1`` replica (the samples).
 - **potential_energy** - minus the model's log joint at ``z``.
 - **accept_prob** - acceptance probability of the ``t = 1`` replica's last Grid-Walk move.
 - **stats** - :class:`~bicrl.samplers.metropolis.MoveStats` of the ``t = 1`` replica's
   moves (before the step's swaps): running mean of ``accept_prob`` (also readable as
   ``mean_accept_prob``), proposed and accepted bit flips and penalty moves.
 - **replica_z** - every replica's latent values, leading dimension K + 1 (replica 0 is ``z``).
 - **replica_log_prior**, **replica_log_likelihood** - (K + 1,) parts of their log joints.
 - **replica_values** - (K + 1, S) their value functions (the warm starts).
 - **swaps** - :class:`SwapStats`: (K,) proposed and accepted swaps per adjacent pair ``(k, k + 1)``.
 - **map_estimate** - :class:`~bicrl.samplers.metropolis.MapEstimate`: the highest
   log-joint state the ``t = 1`` replica visited.
 - **rng_key** - the key of the next step.
"""


def validate_temperatures(temperatures) -> tuple[float, ...]:
    """Check a temperature ladder ``1 = t_0 > t_1 > ... > t_K >= 0`` (K >= 1).

    Raises
    ------
    ValueError
        Naming ``temperatures`` and showing the bad ladder.
    """
    try:
        values = tuple(float(t) for t in temperatures)
    except (TypeError, ValueError):
        raise ValueError(f"temperatures must be a sequence of numbers, got {temperatures!r}") from None
    if len(values) < 2:
        raise ValueError(f"temperatures needs at least two values (1 and a lower one), got {values}")
    if not all(np.isfinite(values)):
        raise ValueError(f"temperatures must be finite, got {values}")
    if values[0] != 1.0:
        raise ValueError(f"temperatures must start at 1 (the posterior), got {values}")
    if values[-1] < 0.0:
        raise ValueError(f"temperatures must be >= 0, got {values}")
    if np.any(np.diff(values) >= 0):
        raise ValueError(f"temperatures must be strictly decreasing, got {values}")
    return values


def swap_log_acceptance(temperatures, log_likelihoods):
    """Log acceptance probability of swapping each adjacent pair of replicas.

    Parameters
    ----------
    temperatures : Array, shape (K + 1,)
    log_likelihoods : Array, shape (K + 1,)
        Of the replicas' current states.

    Returns
    -------
    Array, shape (K,)
        ``min(0, (t_k - t_{k+1}) * (L_{k+1} - L_k))``; ``-inf`` (never swap) where NaN.
    """
    log_ratio = (temperatures[:-1] - temperatures[1:]) * (log_likelihoods[1:] - log_likelihoods[:-1])
    return jnp.where(jnp.isnan(log_ratio), -jnp.inf, jnp.minimum(log_ratio, 0.0))


def swap_permutation(accepted):
    """Replica permutation after accepted swaps of disjoint adjacent pairs.

    Parameters
    ----------
    accepted : Array, shape (K,), bool
        ``accepted[k]``: swap replicas ``k`` and ``k + 1``; no two consecutive pairs.

    Returns
    -------
    Array, shape (K + 1,), int
        ``new_state[k] = old_state[permutation[k]]``.
    """
    false = jnp.zeros((1,), bool)
    with_next = jnp.concatenate([accepted, false])
    with_previous = jnp.concatenate([false, accepted])
    index = jnp.arange(accepted.shape[0] + 1)
    return jnp.where(with_next, index + 1, jnp.where(with_previous, index - 1, index))


class _ReplicaMove(NamedTuple):
    """One chain's Grid-Walk proposals for its replicas."""

    proposal: dict
    is_flip: jnp.ndarray
    penalty_correction: jnp.ndarray
    key_accept: jnp.ndarray
    key_swap: jnp.ndarray
    key_next: jnp.ndarray


class ReplicaExchange(ChainBatchedKernel):
    """Parallel tempering of the BICRL posterior with Grid-Walk moves; keeps the ``t = 1`` replica.

    Parameters
    ----------
    model : callable
        The BICRL model (default :func:`bicrl.model.bicrl_model`), or one with the same
        sites, a ``warm_start`` keyword and the likelihood as an observed site.
    temperatures : sequence of float
        ``1 = t_0 > t_1 > ... > t_K >= 0``; default :data:`DEFAULT_TEMPERATURES`.
    flip_ratio, step_size
        Grid-Walk settings of every replica (see :class:`~bicrl.samplers.GridWalk`).
    init : {"all_off", "prior"}
        How to start without explicit ``init_params``. Every replica starts from the same
        point, the one :class:`~bicrl.samplers.GridWalk` starts from for the same key.
    penalty_jump : float
        Probability in [0, 1] that a replica's penalty move draws from the prior (see
        :func:`~bicrl.samplers.density.propose_penalty`); default 0, Grid Walk's moves.

    Examples
    --------
    >>> mcmc = MCMC(ReplicaExchange(temperatures=(1, 0.3, 0)), num_warmup=0, num_samples=4000)  # doctest: +SKIP
    >>> mcmc.run(jax.random.key(0), mdp, demonstrations, beta=1.0)  # doctest: +SKIP
    """

    def __init__(
        self,
        model=bicrl_model,
        temperatures=DEFAULT_TEMPERATURES,
        flip_ratio: float = 20.0,
        step_size: float = 1.0,
        init: str = "all_off",
        penalty_jump: float = 0.0,
    ):
        self._configure(model, flip_ratio, step_size, init)
        self.temperatures = validate_temperatures(temperatures)
        self.penalty_jump = validate_penalty_jump(penalty_jump)
        self._penalty_prior = None

    @property
    def n_replicas(self) -> int:
        return len(self.temperatures)

    def _init_chains(self, keys, init_params, model_args, model_kwargs):
        z, key_state = self._starting_points(keys, init_params, model_args, model_kwargs)
        mdp = model_args[0] if model_args else model_kwargs["mdp"]
        n_chains, n_states = z[CONSTRAINTS_SITE].shape
        n_replicas = self.n_replicas
        replica_z = jax.tree.map(lambda x: jnp.repeat(x[:, None], n_replicas, axis=1), z)
        parts = self._evaluate_chains(
            replica_z, jnp.zeros((n_chains, n_replicas, n_states), mdp.rewards.dtype), model_args, model_kwargs
        )
        log_joint = parts.log_prior[:, 0] + parts.log_likelihood[:, 0]
        pair_zero = jnp.zeros((n_chains, n_replicas - 1), jnp.int32)
        return TemperedState(
            i=jnp.zeros(n_chains, jnp.int32),
            z=z,
            potential_energy=-log_joint,
            accept_prob=jnp.zeros_like(log_joint),
            stats=start_move_stats(log_joint),
            replica_z=replica_z,
            replica_log_prior=parts.log_prior,
            replica_log_likelihood=parts.log_likelihood,
            replica_values=parts.value_function,
            swaps=SwapStats(pair_zero, pair_zero),
            map_estimate=MapEstimate(z, -log_joint),
            rng_key=key_state,
        )

    def _sample_chains(self, states, model_args, model_kwargs):
        """One step of every chain (leading chain dim); all replicas' solves in one flat batch."""
        states = self._split_keys_and_redraw_probability(states, model_args, model_kwargs)
        moves = jax.vmap(self._propose)(states)
        parts = self._evaluate_chains(moves.proposal, states.replica_values, model_args, model_kwargs)
        return jax.vmap(self._finish)(states, moves, parts)

    def _resample_probability(self, keys, states, model_args, model_kwargs):
        """Conjugate Gibbs step on every replica's ``constraint_probability`` (t does not enter it)."""
        dtype = states.replica_values.dtype
        n_replicas = self.n_replicas

        def draw_one(key, constraints):
            return conjugate_probability(key, self._beta_prior, constraints, dtype)

        draw_replicas = jax.vmap(lambda key, c: jax.vmap(draw_one)(jax.random.split(key, n_replicas), c))
        probability = draw_replicas(keys, states.replica_z[CONSTRAINTS_SITE])
        replica_z = {**states.replica_z, CONSTRAINT_PROBABILITY_SITE: probability}
        # The rewards are unchanged, so these solves stop after one sweep.
        parts = self._evaluate_chains(replica_z, states.replica_values, model_args, model_kwargs)
        z = jax.tree.map(lambda x: x[:, 0], replica_z)
        return states._replace(
            z=z,
            replica_z=replica_z,
            replica_log_prior=parts.log_prior,
            potential_energy=-(parts.log_prior[:, 0] + states.replica_log_likelihood[:, 0]),
        )

    def _propose(self, state):
        """Grid-Walk proposals for every replica of one chain."""
        key_move, key_site, key_noise, key_accept, key_swap, key_next = jax.random.split(state.rng_key, 6)
        replica_z = state.replica_z
        constraints = replica_z[CONSTRAINTS_SITE]
        n_replicas, n_states = constraints.shape
        is_flip = draw_is_flip(key_move, self.flip_ratio, (n_replicas,))
        site = jax.random.randint(key_site, (n_replicas,), 0, n_states)
        flip_mask = jnp.arange(n_states)[None, :] == site[:, None]
        flipped = jnp.where(flip_mask, 1 - constraints, constraints)
        moved_penalty, penalty_correction = propose_penalty(
            key_noise, replica_z[PENALTY_SITE], self.step_size, self.penalty_jump, self._penalty_prior
        )
        proposal = flip_or_penalty(replica_z, is_flip, flipped, moved_penalty)
        correction = jnp.where(is_flip, 0.0, penalty_correction)
        return _ReplicaMove(proposal, is_flip, correction, key_accept, key_swap, key_next)

    def _finish(self, state, move, parts):
        """Metropolis test of every replica's move, then the even- or odd-pair swaps."""
        dtype = state.replica_values.dtype
        temperatures = jnp.asarray(self.temperatures, dtype)
        log_ratio = (
            (parts.log_prior - state.replica_log_prior)
            + temperatures * (parts.log_likelihood - state.replica_log_likelihood)
            + move.penalty_correction
        )
        # A NaN likelihood is rejected at every temperature (0 * NaN is NaN too).
        test = metropolis_accept(move.key_accept, log_ratio, dtype)
        replica_z, log_prior, log_likelihood, values = select(
            test.accept,
            (move.proposal, parts.log_prior, parts.log_likelihood, parts.value_function),
            (state.replica_z, state.replica_log_prior, state.replica_log_likelihood, state.replica_values),
        )

        # Swaps: the pairs (k, k + 1) with k of the step's parity, all at once (they are disjoint).
        n_pairs = self.n_replicas - 1
        offered = jnp.arange(n_pairs) % 2 == state.i % 2
        log_swap = swap_log_acceptance(temperatures, log_likelihood)
        swapped = offered & (jnp.log(jax.random.uniform(move.key_swap, (n_pairs,), dtype)) < log_swap)
        permutation = swap_permutation(swapped)
        replica_z, log_prior, log_likelihood, values = jax.tree.map(
            lambda x: x[permutation], (replica_z, log_prior, log_likelihood, values)
        )

        z = jax.tree.map(lambda x: x[0], replica_z)
        potential_energy = -(log_prior[0] + log_likelihood[0])
        i = state.i + 1
        return TemperedState(
            i=i,
            z=z,
            potential_energy=potential_energy,
            accept_prob=test.accept_prob[0],
            stats=update_move_stats(state.stats, i, test.accept_prob[0], move.is_flip[0], test.accept[0]),
            replica_z=replica_z,
            replica_log_prior=log_prior,
            replica_log_likelihood=log_likelihood,
            replica_values=values,
            swaps=SwapStats(state.swaps.proposals + offered, state.swaps.accepts + swapped),
            map_estimate=update_map(state.map_estimate, z, potential_energy),
            rng_key=move.key_next,
        )

    def get_diagnostics_str(self, state):
        rates = np.asarray(state.swaps.accepts) / np.maximum(np.asarray(state.swaps.proposals), 1)
        return "swap acc. " + " ".join(f"{rate:.2f}" for rate in np.ravel(rates))
