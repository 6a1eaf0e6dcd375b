"""Grid Walk: the paper's Metropolis sampler (Algorithm 1) as a NumPyro kernel.

Each step proposes, with probability ``flip_ratio / (flip_ratio + 1)``, to flip one
uniformly chosen bit of ``constraints``, and otherwise to add ``N(0, step_size^2)`` to
``penalty``; both proposals are symmetric, so the Metropolis ratio is the ratio of
the model's log joints (prior included; a penalty outside the prior's support has
log joint -inf and a NaN log joint is rejected, never accepted). With a hierarchical
``Beta(a, b)`` constraint prior, every step first redraws ``constraint_probability``
from its conjugate conditional ``Beta(a + sum C, b + S - sum C)`` (a Gibbs step; the
likelihood does not depend on it). With a latent rationality (a ``beta_prior``), every
step then makes one random-walk move on ``log(beta)``
(:mod:`~bicrl.samplers.rationality_moves`), warm-started at the same rewards: one per
demonstrator, each with its own accept test, for one ``beta`` per demonstrator, and with a
hierarchical rationality (a ``beta_scale_prior``) one more on ``log(beta_scale)`` after them.

Value iteration is warm-started from the current state's value function, which the
state carries: the proposal's log joint is computed by the model itself (through
:func:`numpyro.infer.util.log_density`) with ``warm_start`` set, so the acceptance
test uses the model's own density and only the solver's starting point changes.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from numpyro.infer.util import log_density
from numpyro.util import is_prng_key

from bicrl.model.bicrl_model import (
    CONSTRAINT_PROBABILITY_SITE,
    CONSTRAINTS_SITE,
    PENALTY_SITE,
    RATIONALITY_SCALE_SITE,
    RATIONALITY_SITE,
    VALUE_FUNCTION_SITE,
    bicrl_model,
)
from bicrl.samplers.density import check_finite_start, find_beta_prior
from bicrl.samplers.initialization import initial_latent_values
from bicrl.samplers.metropolis import (
    MapEstimate,
    MetropolisKernel,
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
from bicrl.samplers.rationality_moves import (
    propose_log_rationality,
    rationality_prior_of,
    rationality_scale_prior_of,
)

__all__ = ["GridWalk", "GridWalkState"]


class GridWalkState(NamedTuple):
    # The fields' order gives the order of the leaves a checkpoint stores (bicrl.checkpoint):
    # the nested counters and MAP take the places their flat fields had.
    i: jnp.ndarray
    z: dict
    potential_energy: jnp.ndarray
    value_function: jnp.ndarray
    accept_prob: jnp.ndarray
    stats: MoveStats
    map_estimate: MapEstimate
    rng_key: jnp.ndarray

    mean_accept_prob = mean_accept_prob_of_stats


GridWalkState.__doc__ = """State of :class:`GridWalk`.

 - **i** - iteration (0 at the start).
 - **z** - current latent values: ``constraints`` int32 (S,), ``penalty`` (), and
   ``constraint_probability`` () with a Beta prior, ``beta`` () or (D,) with a beta prior,
   ``beta_scale`` () with a hierarchical one.
 - **potential_energy** - minus the model's log joint at ``z``.
 - **value_function** - (S,) value function of ``z``'s constrained MDP (the warm start).
 - **accept_prob** - Metropolis acceptance probability of the last bit-flip or penalty
   proposal (the beta and scale moves' are not recorded).
 - **stats** - :class:`~bicrl.samplers.metropolis.MoveStats`: running mean of
   ``accept_prob`` (also readable as ``mean_accept_prob``), counts of proposed and
   accepted bit flips and penalty moves.
 - **map_estimate** - :class:`~bicrl.samplers.metropolis.MapEstimate`: the highest
   log-joint state visited so far and minus its log joint.
 - **rng_key** - the key of the next step.
"""


class GridWalk(MetropolisKernel):
    """The paper's Grid Walk (Algorithm 1) for :func:`~bicrl.model.bicrl_model` with any priors.

    Parameters
    ----------
    model : callable
        The BICRL model (default :func:`bicrl.model.bicrl_model`), or one with the same
        sites and a ``warm_start`` keyword.
    flip_ratio : float
        Constraint moves per penalty move (> 0); default 20 as in the paper.
    step_size : float
        Standard deviation of the Gaussian penalty proposal (> 0); default 1.
    init : {"all_off", "prior"}
        How to start a chain without explicit ``init_params`` (see
        :mod:`bicrl.samplers.initialization`). Default ``"all_off"``.

    Raises
    ------
    ValueError
        Naming the setting that is out of range.

    Examples
    --------
    >>> mcmc = MCMC(GridWalk(), num_warmup=0, num_samples=4000)  # doctest: +SKIP
    >>> mcmc.run(jax.random.key(0), mdp, demonstrations, beta=1.0)  # doctest: +SKIP
    """

    # Not a ChainBatchedKernel: Grid Walk vmaps its one-chain step on the model's own
    # log_density, where those kernels evaluate a flat batch through split_log_density,
    # which adds the sites' log densities in another order (prior and likelihood apart):
    # its log joints, and so its draws, would not stay bitwise the same.

    def __init__(self, model=bicrl_model, flip_ratio: float = 20.0, step_size: float = 1.0, init: str = "all_off"):
        self._configure(model, flip_ratio, step_size, init)
        self._latent_rationality = False
        self._hierarchical_rationality = False

    def _log_joint(self, z, warm_start, model_args, model_kwargs):
        """Log joint of ``z`` and the value function solved from ``warm_start``."""
        log_joint, trace = log_density(self._model, model_args, {**model_kwargs, "warm_start": warm_start}, z)
        in_support = jnp.all(trace[PENALTY_SITE]["fn"].support(z[PENALTY_SITE]))
        for name in (RATIONALITY_SITE, RATIONALITY_SCALE_SITE):
            if name in z:
                # NumPyro's Uniform.log_prob does not check its support either.
                in_support = in_support & jnp.all(trace[name]["fn"].support(z[name]))
        log_joint = jnp.where(in_support, log_joint, -jnp.inf)
        return log_joint, trace[VALUE_FUNCTION_SITE]["value"]

    def init(self, rng_key, num_warmup, init_params, model_args, model_kwargs):
        self._beta_prior = find_beta_prior(self._model, model_args, model_kwargs, "GridWalk", latent_rationality=True)
        self._latent_rationality = rationality_prior_of(self._model, model_args, model_kwargs) is not None
        self._hierarchical_rationality = rationality_scale_prior_of(self._model, model_args, model_kwargs) is not None

        def init_one(rng_key, init_params):
            key_init, key_state = jax.random.split(rng_key)
            if init_params is None:
                init_params = initial_latent_values(key_init, self._model, model_args, model_kwargs, self.init_strategy)
            z = {name: jnp.asarray(value) for name, value in init_params.items()}
            z[CONSTRAINTS_SITE] = z[CONSTRAINTS_SITE].astype(jnp.int32)
            mdp = model_args[0] if model_args else model_kwargs["mdp"]
            cold_start = jnp.zeros(mdp.n_states, mdp.rewards.dtype)
            log_joint, values = self._log_joint(z, cold_start, model_args, model_kwargs)
            return GridWalkState(
                i=jnp.zeros((), jnp.int32),
                z=z,
                potential_energy=-log_joint,
                value_function=values,
                accept_prob=jnp.zeros((), log_joint.dtype),
                stats=start_move_stats(log_joint),
                map_estimate=MapEstimate(z, -log_joint),
                rng_key=key_state,
            )

        # Jitted: run eagerly, the cold solve and the prior trace would dispatch op by op.
        if is_prng_key(rng_key):
            state = jax.jit(init_one)(rng_key, init_params)
            self._sample_fn = self._sample_one
        else:
            # chain_method="vectorized": MCMC hands over a batch of keys and the kernel vmaps itself.
            state = jax.jit(jax.vmap(init_one))(rng_key, init_params)
            self._sample_fn = jax.vmap(self._sample_one, in_axes=(0, None, None))
        check_finite_start(state.potential_energy)
        return state

    def sample(self, state, model_args, model_kwargs):
        return self._sample_fn(state, model_args, model_kwargs)

    def _sample_one(self, state, model_args, model_kwargs):
        key_gibbs, key_move, key_site, key_noise, key_accept, key_next = jax.random.split(state.rng_key, 6)
        z, potential_energy, values = state.z, state.potential_energy, state.value_function
        constraints = z[CONSTRAINTS_SITE]
        n_states = constraints.shape[0]

        if self._beta_prior is not None:
            # Conjugate Gibbs step: p | C ~ Beta(a + k, b + S - k); the likelihood ignores p.
            a, b = self._beta_prior
            n_on = jnp.sum(constraints)
            probability = jax.random.beta(key_gibbs, a + n_on, b + n_states - n_on, dtype=values.dtype)
            z = {**z, CONSTRAINT_PROBABILITY_SITE: probability}
            log_joint, values = self._log_joint(z, values, model_args, model_kwargs)
            potential_energy = -log_joint

        if self._latent_rationality:
            # Keys of its own, split off the next step's: without a beta prior every key is as it was.
            key_next, key_rationality = jax.random.split(key_next)
            if self._hierarchical_rationality:
                # Split off the betas' key: without a scale their keys stay as they were.
                key_rationality, key_scale = jax.random.split(key_rationality)
            z, potential_energy, values = self._rationality_move(
                key_rationality, z, potential_energy, values, model_args, model_kwargs
            )
            if self._hierarchical_rationality:
                # Given the betas, the scale's conditional holds only priors (rationality_moves).
                z, potential_energy, values = self._one_rationality_move(
                    key_scale, z, potential_energy, values, model_args, model_kwargs, site=RATIONALITY_SCALE_SITE
                )

        is_flip = draw_is_flip(key_move, self.flip_ratio)
        site = jax.random.randint(key_site, (), 0, n_states)
        flipped = constraints.at[site].set(1 - constraints[site])
        moved_penalty = z[PENALTY_SITE] + self.step_size * jax.random.normal(key_noise, dtype=values.dtype)
        proposal = flip_or_penalty(z, is_flip, flipped, moved_penalty)
        proposal_log_joint, proposal_values = self._log_joint(proposal, values, model_args, model_kwargs)
        # Both proposals are symmetric: the ratio of the log joints.
        test = metropolis_accept(key_accept, proposal_log_joint + potential_energy, values.dtype)

        new_z = select(test.accept, proposal, z)
        new_potential = jnp.where(test.accept, -proposal_log_joint, potential_energy)
        i = state.i + 1
        return GridWalkState(
            i=i,
            z=new_z,
            potential_energy=new_potential,
            value_function=jnp.where(test.accept, proposal_values, values),
            accept_prob=test.accept_prob,
            stats=update_move_stats(state.stats, i, test.accept_prob, is_flip, test.accept),
            map_estimate=update_map(state.map_estimate, new_z, new_potential),
            rng_key=key_next,
        )

    def _rationality_move(self, rng_key, z, potential_energy, values, model_args, model_kwargs):
        """One Metropolis-Hastings move on ``log(beta)`` (on each demonstrator's in turn, for a
        ``beta`` of shape (D,)); ``(z, potential_energy, values)`` after it."""
        if z[RATIONALITY_SITE].ndim == 1:
            n_demonstrators = z[RATIONALITY_SITE].shape[0]
            keys = jax.random.split(rng_key, n_demonstrators)
            for demonstrator in range(n_demonstrators):
                z, potential_energy, values = self._one_rationality_move(
                    keys[demonstrator], z, potential_energy, values, model_args, model_kwargs, demonstrator
                )
            return z, potential_energy, values
        return self._one_rationality_move(rng_key, z, potential_energy, values, model_args, model_kwargs)

    def _one_rationality_move(
        self, rng_key, z, potential_energy, values, model_args, model_kwargs, demonstrator=None, site=RATIONALITY_SITE
    ):
        """The move of :meth:`_rationality_move` on ``beta`` (), or on its entry ``demonstrator``
        alone: the betas are conditionally independent given the bits and the penalty, so that
        one at a time, each with its own accept test, is a valid Metropolis-within-Gibbs scan.
        With ``site="beta_scale"`` the same walk on the shared scale (its conditional given the
        betas is one more factor of that scan)."""
        key_noise, key_accept = jax.random.split(rng_key)
        current = z[site]
        if demonstrator is None:
            proposed, log_correction = propose_log_rationality(key_noise, current)
        else:
            proposed, log_correction = propose_log_rationality(key_noise, current[demonstrator])
            proposed = current.at[demonstrator].set(proposed)
        proposal = {**z, site: proposed}
        # The rewards are unchanged: the solve from the current value function converges at once.
        proposal_log_joint, proposal_values = self._log_joint(proposal, values, model_args, model_kwargs)
        test = metropolis_accept(key_accept, proposal_log_joint + potential_energy + log_correction, values.dtype)
        return (
            select(test.accept, proposal, z),
            jnp.where(test.accept, -proposal_log_joint, potential_energy),
            jnp.where(test.accept, proposal_values, values),
        )
