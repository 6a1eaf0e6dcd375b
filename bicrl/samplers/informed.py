"""An informed (locally balanced) single-bit-flip kernel (Zanella 2020).

A constraint move looks at all ``n`` one-bit neighbours ``y_k = flip_k(x)`` of the
current state (same penalty) and proposes ``y_k`` with probability

    Q(x -> y_k) = sqrt(pi(y_k) / pi(x)) / Z(x),      Z(x) = sum_k sqrt(pi(y_k) / pi(x)),

the locally balanced proposal with balancing function ``g(t) = sqrt(t)`` (Zanella,
"Informed proposals for local MCMC in discrete spaces", JASA 2020). The exact
Metropolis-Hastings ratio of that move is

    pi(y) Q(y -> x) / (pi(x) Q(x -> y)) = Z(x) / Z(y),

so the kernel also needs the neighbourhood of the proposal ``y``. Both are evaluated in
one vmapped batch of warm-started value-iteration solves (``n`` neighbours plus the batch
centre), and the proposal's neighbourhood is cached in the state: once accepted it *is*
the next step's neighbourhood, so each step costs one batch of ``n + 1`` solves. A NaN
log joint (value iteration did not converge) gets zero proposal weight and is never
accepted.

A penalty move (chosen with probability ``1 / (flip_ratio + 1)``, as in Grid Walk) is a
Gaussian random-walk Metropolis step on ``penalty`` (optionally, with probability
``penalty_jump``, an independent draw from the penalty's prior); its batch evaluates the
proposed point and its ``n`` neighbours, which become the cache when it is accepted. With a
hierarchical ``Beta(a, b)`` constraint prior, every step first redraws
``constraint_probability`` from its conjugate conditional (a Gibbs step, as in Grid Walk).

:class:`~bicrl.samplers.multiflip.InformedMultiFlip` (registry name ``multiflip``) uses the same batch for a
product proposal that flips many bits per move, each with its scaled Gibbs probability.

Cost: one batch of ``n + 1`` solves per step, all chains' batches flattened into one
``vmap`` (a ``vmap`` nested in the chains' one is much slower on XLA's CPU). On a CPU the
solves are compute-bound and the batch runs until its slowest member converges, so a step
costs many Grid-Walk steps; on an accelerator the batch is nearly free, which is where this
kernel is meant to pay off (figures: ``benchmarks/README.md``, ``benchmarks/compare_kernels.py``).

The kernels cache the neighbours' *log-likelihoods*; their priors come from the closed
form of a one-bit change of the plate of Bernoullis (:func:`~bicrl.samplers.density.bit_log_priors`),
so a change of the shared probability does not invalidate the cache.

The single-flip move itself (weights, proposal, MH ratio) is in
:mod:`bicrl.samplers.informed_proposals`; its names are importable from here as well.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from bicrl.model.bicrl_model import CONSTRAINT_PROBABILITY_SITE, CONSTRAINTS_SITE, PENALTY_SITE, bicrl_model
from bicrl.samplers.chain_batched import ChainBatchedKernel
from bicrl.samplers.density import conjugate_probability, propose_penalty, validate_penalty_jump
from bicrl.samplers.informed_proposals import (
    FlipOutcome,
    FlipProposal,
    informed_log_acceptance,
    informed_log_weights,
    neighbour_log_weights,
    single_flip_outcome,
    single_flip_proposal,
)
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
    "FlipOutcome",
    "FlipProposal",
    "InformedFlip",
    "InformedState",
    "informed_log_acceptance",
    "informed_log_weights",
    "neighbour_log_weights",
    "single_flip_outcome",
    "single_flip_proposal",
]


class InformedState(NamedTuple):
    # The fields' order gives the order of the leaves a checkpoint stores (bicrl.checkpoint):
    # the nested counters and MAP take the places their flat fields had.
    i: jnp.ndarray
    z: dict
    potential_energy: jnp.ndarray
    log_prior: jnp.ndarray
    log_likelihood: jnp.ndarray
    value_function: jnp.ndarray
    bit_log_prior: jnp.ndarray
    neighbour_log_likelihood: jnp.ndarray
    neighbour_values: jnp.ndarray
    accept_prob: jnp.ndarray
    stats: MoveStats
    map_estimate: MapEstimate
    rng_key: jnp.ndarray

    mean_accept_prob = mean_accept_prob_of_stats


InformedState.__doc__ = """State of :class:`InformedFlip` and :class:`~bicrl.samplers.multiflip.InformedMultiFlip`.

 - **i** - iteration (0 at the start).
 - **z** - current latent values: ``constraints`` int32 (S,), ``penalty`` (), and
   ``constraint_probability`` () with a Beta prior.
 - **potential_energy** - minus the model's log joint at ``z``.
 - **log_prior**, **log_likelihood** - the two parts of the log joint at ``z``.
 - **value_function** - (S,) value function of ``z`` (the warm start).
 - **bit_log_prior** - (2, S) ``log P(C_s = 0)``, ``log P(C_s = 1)`` under the current prior.
 - **neighbour_log_likelihood** - (S,) log-likelihood of ``z`` with bit ``k`` flipped.
 - **neighbour_values** - (S, S) value function of each neighbour (row ``k``).
 - **accept_prob** - Metropolis-Hastings acceptance probability of the last move.
 - **stats** - :class:`~bicrl.samplers.metropolis.MoveStats` (running mean of
   ``accept_prob``, also readable as ``mean_accept_prob``; counts of flip and penalty
   moves and their acceptances).
 - **map_estimate** - :class:`~bicrl.samplers.metropolis.MapEstimate`, the highest
   log-joint state visited so far.
 - **rng_key** - the key of the next step.
"""


class _MovePlan(NamedTuple):
    """One chain's drawn move, before its batch of solves."""

    is_flip: jnp.ndarray
    flip: FlipProposal
    centre: dict
    centre_warm: jnp.ndarray
    neighbour_warm: jnp.ndarray
    penalty_correction: jnp.ndarray
    key_accept: jnp.ndarray
    key_next: jnp.ndarray


class InformedFlip(ChainBatchedKernel):
    """Locally balanced single-bit flips with an exact MH correction, plus Grid-Walk penalty moves.

    Parameters
    ----------
    model : callable
        The BICRL model (default :func:`bicrl.model.bicrl_model`), or one with the same
        sites and a ``warm_start`` keyword.
    flip_ratio : float
        Constraint moves per penalty move (> 0). Every move costs one batch of ``n + 1``
        solves, so the default (4) spends more of them on the penalty than Grid Walk's 20.
    step_size : float
        Standard deviation of the Gaussian penalty proposal (> 0).
    init : {"all_off", "prior"}
        How to start a chain without explicit ``init_params``; the same draws as
        :class:`~bicrl.samplers.GridWalk` for the same key.
    penalty_jump : float
        Probability in [0, 1] that a penalty move draws from the penalty's prior instead of
        a Gaussian step (see :func:`~bicrl.samplers.density.propose_penalty`). Default 0:
        Grid Walk's penalty moves.

    Examples
    --------
    >>> mcmc = MCMC(InformedFlip(), num_warmup=0, num_samples=1000)  # doctest: +SKIP
    >>> mcmc.run(jax.random.key(0), mdp, demonstrations, beta=1.0)  # doctest: +SKIP
    """

    def __init__(
        self,
        model=bicrl_model,
        flip_ratio: float = 4.0,
        step_size: float = 1.0,
        init: str = "all_off",
        penalty_jump: float = 0.0,
    ):
        self._configure(model, flip_ratio, step_size, init)
        self.penalty_jump = validate_penalty_jump(penalty_jump)
        self._penalty_prior = None
        # The constraint move, as NumPyro's HMCGibbs picks its Gibbs proposal: one function
        # draws it, one evaluates its MH ratio on the batch (InformedMultiFlip swaps both).
        self._propose_flip = single_flip_proposal
        self._flip_outcome = single_flip_outcome

    def _neighbourhoods(self, z, centre_warm, neighbour_warm, model_args, model_kwargs):
        """Every chain's ``z`` and its n one-bit neighbours, in one batch of ``C (n + 1)`` solves.

        Parameters
        ----------
        z : dict
            Latent values with a leading chain dimension ``C``.
        centre_warm : Array, shape (C, S)
        neighbour_warm : Array, shape (C, n, S)

        Returns
        -------
        DensityParts
            With leading dims ``(C, n + 1)``: entry 0 is ``z``, entry ``k + 1`` is ``z`` with bit ``k`` flipped.
        """
        constraints = z[CONSTRAINTS_SITE]
        n_chains, n_states = constraints.shape
        flips = jnp.where(jnp.eye(n_states, dtype=bool), 1 - constraints[:, None, :], constraints[:, None, :])
        params = {name: jnp.repeat(value[:, None], n_states + 1, axis=1) for name, value in z.items()}
        params[CONSTRAINTS_SITE] = jnp.concatenate([constraints[:, None], flips], axis=1)
        warm_starts = jnp.concatenate([centre_warm[:, None], neighbour_warm], axis=1)
        return self._evaluate_chains(params, warm_starts, model_args, model_kwargs)

    def _init_chains(self, keys, init_params, model_args, model_kwargs):
        z, key_state = self._starting_points(keys, init_params, model_args, model_kwargs)
        mdp = model_args[0] if model_args else model_kwargs["mdp"]
        n_chains, n_states = z[CONSTRAINTS_SITE].shape
        cold_start = jnp.zeros((n_chains, n_states), mdp.rewards.dtype)
        values = self._evaluate_one_per_chain(z, cold_start, model_args, model_kwargs).value_function
        parts = self._neighbourhoods(
            z, values, jnp.broadcast_to(values[:, None], (n_chains, n_states, n_states)), model_args, model_kwargs
        )
        log_prior, log_likelihood = parts.log_prior[:, 0], parts.log_likelihood[:, 0]
        log_joint = log_prior + log_likelihood
        return InformedState(
            i=jnp.zeros(n_chains, jnp.int32),
            z=z,
            potential_energy=-log_joint,
            log_prior=log_prior,
            log_likelihood=log_likelihood,
            value_function=parts.value_function[:, 0],
            bit_log_prior=parts.bit_log_prior[:, 0],
            neighbour_log_likelihood=parts.log_likelihood[:, 1:],
            neighbour_values=parts.value_function[:, 1:],
            accept_prob=jnp.zeros_like(log_joint),
            stats=start_move_stats(log_joint),
            map_estimate=MapEstimate(z, -log_joint),
            rng_key=key_state,
        )

    def _sample_chains(self, states, model_args, model_kwargs):
        """One step of every chain (leading chain dim); all solves in one flat batch."""
        states = self._split_keys_and_redraw_probability(states, model_args, model_kwargs)
        plans = jax.vmap(self._propose)(states)
        parts = self._neighbourhoods(plans.centre, plans.centre_warm, plans.neighbour_warm, model_args, model_kwargs)
        return jax.vmap(self._finish)(states, plans, parts)

    def _resample_probability(self, keys, states, model_args, model_kwargs):
        """Conjugate Gibbs step on ``constraint_probability``; the neighbour likelihoods stay valid."""
        dtype = states.value_function.dtype
        probability = jax.vmap(lambda key, c: conjugate_probability(key, self._beta_prior, c, dtype))(
            keys, states.z[CONSTRAINTS_SITE]
        )
        z = {**states.z, CONSTRAINT_PROBABILITY_SITE: probability}
        # The rewards are unchanged, so these solves stop after one sweep.
        parts = self._evaluate_one_per_chain(z, states.value_function, model_args, model_kwargs)
        return states._replace(
            z=z,
            log_prior=parts.log_prior,
            potential_energy=-(parts.log_prior + states.log_likelihood),
            bit_log_prior=parts.bit_log_prior,
        )

    def _propose(self, state):
        """Draw the move of one chain: the batch centre and the warm starts of its neighbourhood."""
        key_move, key_flip, key_noise, key_accept, key_next = jax.random.split(state.rng_key, 5)
        z = state.z
        flip = self._propose_flip(state, key_flip)
        moved_penalty, penalty_correction = propose_penalty(
            key_noise, z[PENALTY_SITE], self.step_size, self.penalty_jump, self._penalty_prior
        )
        is_flip = draw_is_flip(key_move, self.flip_ratio)
        return _MovePlan(
            is_flip=is_flip,
            flip=flip,
            centre=flip_or_penalty(z, is_flip, flip.flipped, moved_penalty),
            centre_warm=jnp.where(is_flip, flip.centre_warm, state.value_function),
            neighbour_warm=jnp.where(is_flip, flip.neighbour_warm, state.neighbour_values),
            penalty_correction=penalty_correction,
            key_accept=key_accept,
            key_next=key_next,
        )

    def _finish(self, state, plan, parts):
        """Accept or reject one chain's move, given its batch (``parts`` with leading dim n + 1)."""
        is_flip = plan.is_flip
        centre_log_prior, centre_log_likelihood = parts.log_prior[0], parts.log_likelihood[0]
        flip = self._flip_outcome(state, plan, parts)
        # Penalty: a random walk (symmetric) or a prior draw (penalty_correction).
        penalty_log_ratio = (
            centre_log_prior
            + centre_log_likelihood
            - (state.log_prior + state.log_likelihood)
            + plan.penalty_correction
        )
        test = metropolis_accept(
            plan.key_accept, jnp.where(is_flip, flip.log_ratio, penalty_log_ratio), state.value_function.dtype
        )
        accept = test.accept

        def proposed(flip_value, penalty_value, current):
            return jnp.where(accept, jnp.where(is_flip, flip_value, penalty_value), current)

        new_z = select(accept, plan.centre, state.z)
        new_log_prior = jnp.where(accept, centre_log_prior, state.log_prior)
        new_log_likelihood = proposed(flip.log_likelihood, centre_log_likelihood, state.log_likelihood)
        new_potential = -(new_log_prior + new_log_likelihood)
        i = state.i + 1
        return InformedState(
            i=i,
            z=new_z,
            potential_energy=new_potential,
            log_prior=new_log_prior,
            log_likelihood=new_log_likelihood,
            value_function=proposed(flip.value_function, parts.value_function[0], state.value_function),
            bit_log_prior=state.bit_log_prior,
            neighbour_log_likelihood=proposed(
                flip.neighbour_log_likelihood, parts.log_likelihood[1:], state.neighbour_log_likelihood
            ),
            neighbour_values=proposed(flip.neighbour_values, parts.value_function[1:], state.neighbour_values),
            accept_prob=test.accept_prob,
            stats=update_move_stats(state.stats, i, test.accept_prob, is_flip, accept),
            map_estimate=update_map(state.map_estimate, new_z, new_potential),
            rng_key=plan.key_next,
        )
