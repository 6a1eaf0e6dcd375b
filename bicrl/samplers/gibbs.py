"""Metropolised Gibbs sweeps over the bits and a conditional (griddy) draw of the penalty.

One step of :class:`GibbsSweep` is a sweep:

1. With a hierarchical ``Beta(a, b)`` constraint prior, ``constraint_probability`` is
   redrawn from its conjugate conditional (as in Grid Walk).
2. **Bits.** Every bit is visited once, in a fresh random order, and offered its flip
   with the Metropolised Gibbs acceptance ``min(1, pi(flip_k x) / pi(x))`` (Liu 1996:
   for a binary site this dominates the plain Gibbs draw in Peskun's order, since a
   bit the data ignore flips with probability 1 instead of 1/2). Each visit is one
   warm-started solve. The exact conditional ``P(C_k = 1 | rest)`` comes with it and is
   recorded (``conditional_probability``): its mean over the draws is the
   Rao-Blackwellised estimate of the marginal, whose diagnostics are defined even for a
   bit the data pin to one value (such a bit never moves, but its conditional was
   evaluated at every draw of everything else).
3. **Penalty.** Given the bits, the penalty's conditional is one-dimensional. Its log
   likelihood ``l_j`` is evaluated at the midpoints (in prior quantile) of ``K`` cells of
   equal prior mass, one solve each, warm-started from the previous sweep's grid.
   The proposal density ``q(r) ∝ prior(r) exp(l_j(r))`` (``j(r)`` the cell of ``r``) is
   drawn exactly (a cell from ``softmax(l)``, then the prior truncated to it, by its
   inverse CDF) and corrected by the independence Metropolis-Hastings ratio, in which the
   prior cancels:

       log alpha = [l(r') - l_j(r')] - [l(r) - l_j(r)].

   It is near 1 wherever the likelihood is flat within a cell, and it crosses the whole
   support in one move, however far apart the conditional's modes are. The grid is fixed
   given the bits, so ``penalty_moves`` draws from it cost one solve each.

Penalty priors without ``cdf``/``icdf`` get Gaussian random-walk moves with prior jumps
instead (:func:`~bicrl.samplers.density.propose_penalty`, jump probability 0.5).

A NaN log joint (value iteration did not converge) is never accepted, and a NaN grid
entry gets zero proposal weight.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bicrl.model.bicrl_model import CONSTRAINT_PROBABILITY_SITE, CONSTRAINTS_SITE, PENALTY_SITE, bicrl_model
from bicrl.samplers.chain_batched import ChainBatchedKernel
from bicrl.samplers.density import conjugate_probability, propose_penalty
from bicrl.samplers.metropolis import MapEstimate, metropolis_accept, running_mean, select, update_map

__all__ = ["GibbsSweep", "GibbsState", "penalty_cells", "validate_grid_size"]


class GibbsState(NamedTuple):
    i: jnp.ndarray
    z: dict
    potential_energy: jnp.ndarray
    log_prior: jnp.ndarray
    log_likelihood: jnp.ndarray
    value_function: jnp.ndarray
    grid_values: jnp.ndarray
    conditional_probability: jnp.ndarray
    accept_prob: jnp.ndarray
    mean_accept_prob: jnp.ndarray
    flip_rate: jnp.ndarray
    penalty_accept_prob: jnp.ndarray
    map_estimate: MapEstimate
    rng_key: jnp.ndarray


GibbsState.__doc__ = """State of :class:`GibbsSweep`.

 - **i** - sweeps done (0 at the start).
 - **z** - current latent values: ``constraints`` int32 (S,), ``penalty`` (), and
   ``constraint_probability`` () with a Beta prior.
 - **potential_energy** - minus the model's log joint at ``z``.
 - **log_prior**, **log_likelihood** - its two parts.
 - **value_function** - (S,) value function of ``z`` (the warm start).
 - **grid_values** - (K, S) value functions at the penalty grid of the last sweep (its
   warm starts; zero-size without a grid).
 - **conditional_probability** - (S,) ``P(C_k = 1 | rest)`` at each bit's visit in the
   last sweep (the Rao-Blackwellised marginal is its mean over draws).
 - **accept_prob** - mean acceptance probability of the last sweep's moves (bits and penalty).
 - **mean_accept_prob** - running mean of ``accept_prob``.
 - **flip_rate** - fraction of bits flipped in the last sweep.
 - **penalty_accept_prob** - mean acceptance probability of the last sweep's penalty moves.
 - **map_estimate** - the highest log-joint state seen at the end of a sweep.
 - **rng_key** - the key of the next sweep.
"""


def validate_grid_size(grid_size) -> int:
    """Check the number of penalty cells; return it as an int.

    Raises
    ------
    ValueError
        Unless it is an integer >= 2.
    """
    if isinstance(grid_size, bool) or not isinstance(grid_size, (int, np.integer)) or grid_size < 2:
        raise ValueError(f"grid_size must be an integer >= 2, got {grid_size!r}")
    return int(grid_size)


def _has_quantiles(prior) -> bool:
    """Whether ``prior`` has a working ``cdf`` and ``icdf`` (checked on the host)."""
    try:
        # Eager even inside the kernel's jitted init: the answer picks the program.
        with jax.ensure_compile_time_eval():
            middle = prior.icdf(jnp.asarray(0.5))
            back = prior.cdf(middle)
    except (NotImplementedError, AttributeError, TypeError, ValueError):
        return False
    return bool(np.isfinite(np.asarray(middle)) and abs(float(back) - 0.5) < 1e-3)


def penalty_cells(prior, grid_size: int, dtype):
    """Midpoints, in prior quantile, of ``grid_size`` cells of equal prior mass.

    Parameters
    ----------
    prior : numpyro Distribution
        With ``icdf``.
    grid_size : int
    dtype : floating dtype

    Returns
    -------
    Array, shape (grid_size,)
        ``icdf((j + 1/2) / grid_size)``.
    """
    quantiles = (jnp.arange(grid_size, dtype=dtype) + 0.5) / grid_size
    return jnp.asarray(prior.icdf(quantiles), dtype)


class GibbsSweep(ChainBatchedKernel):
    """Sweeps of Metropolised Gibbs bit updates and conditional penalty draws (see the module docstring).

    Parameters
    ----------
    model : callable
        The BICRL model (default :func:`bicrl.model.bicrl_model`), or one with the same
        sites and a ``warm_start`` keyword.
    grid_size : int
        Cells of the penalty's conditional proposal (>= 2). Default 16.
    penalty_moves : int
        Independence Metropolis-Hastings penalty draws per sweep from one grid (>= 1). Default 4.
    init : {"all_off", "prior"}
        How to start a chain without explicit ``init_params``. Default ``"prior"``: chains
        start overdispersed, so that their disagreement can show.
    anneal : float
        Share in [0, 1] of the warm-up spent annealing the likelihood (see :meth:`_temperature`).
        Default 0.5.
    walk_step_size : float
        Standard deviation of the random-walk penalty move, used only for penalty priors
        without ``cdf``/``icdf`` (the command line has no flag for it).

    Examples
    --------
    >>> mcmc = MCMC(GibbsSweep(), num_warmup=200, num_samples=2000, num_chains=4)  # doctest: +SKIP
    >>> mcmc.run(jax.random.key(0), mdp, demonstrations, beta=1.0)  # doctest: +SKIP
    """

    def __init__(
        self,
        model=bicrl_model,
        grid_size: int = 16,
        penalty_moves: int = 4,
        init: str = "prior",
        anneal: float = 0.5,
        walk_step_size: float = 1.0,
    ):
        # flip_ratio is Grid Walk's: a sweep visits every bit, so it keeps the frame's default unused.
        self._configure(model, step_size=walk_step_size, init=init)
        self.grid_size = validate_grid_size(grid_size)
        if isinstance(penalty_moves, bool) or not isinstance(penalty_moves, (int, np.integer)) or penalty_moves < 1:
            raise ValueError(f"penalty_moves must be an integer >= 1, got {penalty_moves!r}")
        self.penalty_moves = int(penalty_moves)
        anneal = float(anneal)
        if not 0.0 <= anneal <= 1.0:  # also refuses nan
            raise ValueError(f"anneal must lie in [0, 1], got {anneal}")
        self.anneal = anneal
        self._anneal_sweeps = 0
        self._penalty_prior = None
        self._use_grid = None

    def init(self, rng_key, num_warmup, init_params, model_args, model_kwargs):
        self._use_grid = None  # decided for the penalty prior found by the base class
        self._anneal_sweeps = int(self.anneal * num_warmup)
        return super().init(rng_key, num_warmup, init_params, model_args, model_kwargs)

    def _uses_grid(self) -> bool:
        if self._use_grid is None:
            self._use_grid = _has_quantiles(self._penalty_prior)
        return self._use_grid

    # ------------------------------------------------------------------ init

    def _init_chains(self, keys, init_params, model_args, model_kwargs):
        z, key_state = self._starting_points(keys, init_params, model_args, model_kwargs)
        mdp = model_args[0] if model_args else model_kwargs["mdp"]
        n_chains, n_states = z[CONSTRAINTS_SITE].shape
        dtype = mdp.rewards.dtype
        cold_start = jnp.zeros((n_chains, n_states), dtype)
        parts = self._evaluate_one_per_chain(z, cold_start, model_args, model_kwargs)
        log_prior, log_likelihood, values = parts.log_prior, parts.log_likelihood, parts.value_function
        n_grid = self.grid_size if self._uses_grid() else 0
        log_joint = log_prior + log_likelihood
        zero = jnp.zeros(n_chains, dtype)
        return GibbsState(
            i=jnp.zeros(n_chains, jnp.int32),
            z=z,
            potential_energy=-log_joint,
            log_prior=log_prior,
            log_likelihood=log_likelihood,
            value_function=values,
            grid_values=jnp.broadcast_to(values[:, None], (n_chains, n_grid, n_states)),
            conditional_probability=jnp.zeros((n_chains, n_states), dtype),
            accept_prob=zero,
            mean_accept_prob=zero,
            flip_rate=zero,
            penalty_accept_prob=zero,
            map_estimate=MapEstimate(z, -log_joint),
            rng_key=key_state,
        )

    # ------------------------------------------------------------------ one sweep

    def _sample_chains(self, states, model_args, model_kwargs):
        """One sweep of every chain (leading chain dim).

        The sweep is one ``lax.scan`` over its moves (the shared-probability draw, S bit
        visits, K grid points, ``penalty_moves`` penalty draws), each evaluating one point
        per chain: one value-iteration loop in the compiled program instead of one per
        kind of move (each costs seconds of compilation).
        """
        n_chains, n_states = states.z[CONSTRAINTS_SITE].shape
        dtype = states.value_function.dtype
        use_grid = self._uses_grid()
        n_grid = self.grid_size if use_grid else 0
        n_probability = int(self._beta_prior is not None)
        n_moves = n_probability + n_states + n_grid + self.penalty_moves
        keys = jax.vmap(lambda key: jax.random.split(key, 3), out_axes=1)(states.rng_key)
        key_order, key_moves, key_next = keys
        order = jax.vmap(lambda key: jax.random.permutation(key, n_states))(key_order)
        move_keys = jax.vmap(lambda key: jax.random.split(key, n_moves), out_axes=1)(key_moves)
        chains = jnp.arange(n_chains)
        midpoints = penalty_cells(self._penalty_prior, n_grid, dtype) if use_grid else jnp.zeros((0,), dtype)
        grid_log_likelihood0 = jnp.full((n_chains, n_grid), -jnp.inf, dtype)
        temperature = self._temperature(states.i, dtype)

        def move(carry, inputs):
            z, log_prior, log_likelihood, values, grid_ll, grid_values, conditional, flips, bit_acc, pen_acc = carry
            t, key = inputs
            key_draw, key_within, key_accept = jax.vmap(lambda k: jax.random.split(k, 3), out_axes=1)(key)
            bit_index = t - n_probability
            grid_index = jnp.clip(bit_index - n_states, 0, max(n_grid - 1, 0))
            is_probability = t < n_probability
            is_bit = (bit_index >= 0) & (bit_index < n_states)
            is_grid = (bit_index >= n_states) & (bit_index < n_states + n_grid)
            is_penalty = bit_index >= n_states + n_grid

            # Proposals of every kind (cheap); the move's kind picks one.
            constraints = z[CONSTRAINTS_SITE]
            site = order[chains, jnp.clip(bit_index, 0, n_states - 1)]
            current_bit = constraints[chains, site]
            flipped = constraints.at[chains, site].set(1 - current_bit)
            proposal = {**z, CONSTRAINTS_SITE: jnp.where(is_bit, flipped, constraints)}
            warm = values
            penalty_correction = jnp.zeros(n_chains, dtype)
            # The move's kind is the same for every chain (t is not batched), so lax.cond runs
            # only the proposal it needs: the Beta draw's rejection loop and the penalty's
            # icdf in every bit visit cost a third of a sweep.
            if n_probability:
                proposal[CONSTRAINT_PROBABILITY_SITE] = jax.lax.cond(
                    is_probability,
                    lambda: jax.vmap(lambda k, c: conjugate_probability(k, self._beta_prior, c, dtype))(
                        key_draw, constraints
                    ),
                    lambda: z[CONSTRAINT_PROBABILITY_SITE],
                )
            if use_grid:

                def grid_proposal():
                    cell = jax.vmap(jax.random.categorical)(key_draw, temperature[:, None] * grid_ll)
                    within = jax.vmap(lambda k: jax.random.uniform(k, (), dtype))(key_within)
                    tiny, top = jnp.finfo(dtype).tiny, 1.0 - jnp.finfo(dtype).epsneg
                    quantile = jnp.clip((cell + within) / n_grid, tiny, top)
                    drawn_penalty = jnp.asarray(self._penalty_prior.icdf(quantile), dtype)
                    current_quantile = jnp.asarray(self._penalty_prior.cdf(z[PENALTY_SITE]), dtype)
                    current_cell = jnp.clip(jnp.floor(current_quantile * n_grid).astype(jnp.int32), 0, n_grid - 1)
                    # log q(r) - log q(r') for q(r) ∝ prior(r) exp(t l_j(r)); with the target's prior ratio
                    # (in log_ratio below) the prior cancels: only the likelihood's error within a cell is left.
                    penalty_prior_ratio = self._penalty_prior.log_prob(z[PENALTY_SITE]) - self._penalty_prior.log_prob(
                        drawn_penalty
                    )
                    correction = temperature * (grid_ll[chains, current_cell] - grid_ll[chains, cell]) + jnp.asarray(
                        penalty_prior_ratio, dtype
                    )
                    return drawn_penalty, jnp.asarray(correction, dtype), cell.astype(jnp.int32)

                def no_proposal():
                    return z[PENALTY_SITE], jnp.zeros(n_chains, dtype), jnp.zeros(n_chains, jnp.int32)

                drawn_penalty, penalty_correction, cell = jax.lax.cond(is_penalty, grid_proposal, no_proposal)
                penalty = jnp.where(
                    is_grid, midpoints[grid_index], jnp.where(is_penalty, drawn_penalty, z[PENALTY_SITE])
                )
                warm = jnp.where(
                    is_grid, grid_values[:, grid_index], jnp.where(is_penalty, grid_values[chains, cell], values)
                )
            else:
                walked, correction = jax.vmap(
                    lambda k, p: propose_penalty(k, p, self.step_size, 0.5, self._penalty_prior)
                )(key_draw, z[PENALTY_SITE])
                penalty = jnp.where(is_penalty, walked, z[PENALTY_SITE])
                penalty_correction = correction
            proposal[PENALTY_SITE] = penalty

            parts = self._evaluate_one_per_chain(proposal, warm, model_args, model_kwargs)
            new_log_prior, new_log_likelihood, new_values = parts.log_prior, parts.log_likelihood, parts.value_function
            log_ratio = new_log_prior - log_prior + temperature * (new_log_likelihood - log_likelihood)
            log_ratio = jnp.where(is_penalty, log_ratio + penalty_correction, log_ratio)
            log_ratio = jnp.where(is_penalty & ~jnp.isfinite(new_log_prior), -jnp.inf, log_ratio)
            log_ratio = jnp.where(jnp.isnan(log_ratio), -jnp.inf, log_ratio)
            # The conjugate draw is a Gibbs step: always taken (its likelihood is unchanged).
            log_ratio = jnp.where(is_probability, jnp.inf, log_ratio)
            log_ratio = jnp.where(is_grid, -jnp.inf, log_ratio)
            _, accept_prob, accept = jax.vmap(lambda k, r: metropolis_accept(k, r, dtype))(key_accept, log_ratio)

            # P(C_k = 1 | rest) = sigmoid(log pi(C_k = 1) - log pi(C_k = 0)), from the bit's visit.
            log_odds_on = jnp.where(current_bit == 1, -log_ratio, log_ratio)
            conditional = jnp.where(is_bit, conditional.at[chains, site].set(jax.nn.sigmoid(log_odds_on)), conditional)
            if use_grid:
                grid_ll = jnp.where(
                    is_grid,
                    grid_ll.at[:, grid_index].set(
                        jnp.where(jnp.isnan(new_log_likelihood), -jnp.inf, new_log_likelihood)
                    ),
                    grid_ll,
                )
                grid_values = jnp.where(is_grid, grid_values.at[:, grid_index].set(new_values), grid_values)
            carry = (
                *select(
                    accept,
                    (proposal, new_log_prior, new_log_likelihood, new_values),
                    (z, log_prior, log_likelihood, values),
                ),
                grid_ll,
                grid_values,
                conditional,
                flips + (is_bit & accept),
                bit_acc + jnp.where(is_bit, accept_prob, 0.0),
                pen_acc + jnp.where(is_penalty, accept_prob, 0.0),
            )
            return carry, None

        zero = jnp.zeros(n_chains, dtype)
        carry = (
            states.z,
            states.log_prior,
            states.log_likelihood,
            states.value_function,
            grid_log_likelihood0,
            states.grid_values,
            states.conditional_probability,
            zero,
            zero,
            zero,
        )
        carry, _ = jax.lax.scan(move, carry, (jnp.arange(n_moves), move_keys))
        z, log_prior, log_likelihood, values, _, grid_values, conditional, flips, bit_acc, pen_acc = carry
        potential = -(log_prior + log_likelihood)
        accept_prob = (bit_acc + pen_acc) / (n_states + self.penalty_moves)
        i = states.i + 1
        return GibbsState(
            i=i,
            z=z,
            potential_energy=potential,
            log_prior=log_prior,
            log_likelihood=log_likelihood,
            value_function=values,
            grid_values=grid_values,
            conditional_probability=conditional,
            accept_prob=accept_prob,
            mean_accept_prob=running_mean(states.mean_accept_prob, accept_prob, i),
            flip_rate=flips / n_states,
            penalty_accept_prob=pen_acc / self.penalty_moves,
            map_estimate=update_map(states.map_estimate, z, potential),
            rng_key=key_next,
        )

    def _temperature(self, sweeps_done, dtype):
        """Likelihood temperature of the next sweep, shape (C,): 1 after the annealed warm-up.

        During the first ``anneal * num_warmup`` sweeps it rises geometrically from 1e-3 to 1,
        so that chains started across the prior settle into the posterior's modes in
        proportion to their mass instead of freezing in the first one they meet (a chain
        started on the ridge, a penalty near the nominal reward with dozens of bits on,
        otherwise stays there for thousands of sweeps). Warm-up draws are discarded, so the
        kept draws target the posterior exactly.
        """
        if self._anneal_sweeps == 0:
            return jnp.ones(sweeps_done.shape, dtype)
        progress = jnp.minimum(sweeps_done.astype(dtype) / self._anneal_sweeps, 1.0)
        return jnp.asarray(10.0, dtype) ** (-3.0 * (1.0 - progress))

    def get_diagnostics_str(self, state):
        return f"flip rate {float(state.flip_rate):.2f}, penalty acc. {float(state.penalty_accept_prob):.2f}"
