"""Grid Walk: the paper's Metropolis sampler (Algorithm 1) as a NumPyro kernel.

Each step proposes, with probability ``flip_ratio / (flip_ratio + 1)``, to flip one
uniformly chosen bit of ``constraints``, and otherwise to add ``N(0, step_size^2)`` to
``penalty``; both proposals are symmetric, so the Metropolis ratio is the ratio of
the model's log joints (prior included; a penalty outside the prior's support has
log joint -inf and a NaN log joint is rejected, never accepted). With a hierarchical
``Beta(a, b)`` constraint prior, every step first redraws ``constraint_probability``
from its conjugate conditional ``Beta(a + sum C, b + S - sum C)`` (a Gibbs step; the
likelihood does not depend on it).

Value iteration is warm-started from the current state's value function, which the
state carries: the proposal's log joint is computed by the model itself (through
:func:`numpyro.infer.util.log_density`) with ``warm_start`` set, so the acceptance
test uses the model's own density and only the solver's starting point changes.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from numpyro.infer.mcmc import MCMCKernel
from numpyro.infer.util import log_density
from numpyro.util import is_prng_key

from bicrl.model.bicrl_model import (
    CONSTRAINT_PROBABILITY_SITE,
    CONSTRAINTS_SITE,
    PENALTY_SITE,
    VALUE_FUNCTION_SITE,
    bicrl_model,
)
from bicrl.samplers.density import validate_move_settings
from bicrl.samplers.initialization import initial_latent_values, validate_init_strategy

__all__ = ["GridWalk", "GridWalkState"]


class GridWalkState(NamedTuple):
    i: jnp.ndarray
    z: dict
    potential_energy: jnp.ndarray
    value_function: jnp.ndarray
    accept_prob: jnp.ndarray
    mean_accept_prob: jnp.ndarray
    flip_proposals: jnp.ndarray
    flip_accepts: jnp.ndarray
    penalty_proposals: jnp.ndarray
    penalty_accepts: jnp.ndarray
    map_z: dict
    map_potential_energy: jnp.ndarray
    rng_key: jnp.ndarray


GridWalkState.__doc__ = """State of :class:`GridWalk`.

 - **i** - iteration (0 at the start).
 - **z** - current latent values: ``constraints`` int32 (S,), ``penalty`` (), and
   ``constraint_probability`` () with a Beta prior.
 - **potential_energy** - minus the model's log joint at ``z``.
 - **value_function** - (S,) value function of ``z``'s constrained MDP (the warm start).
 - **accept_prob** - Metropolis acceptance probability of the last proposal.
 - **mean_accept_prob** - running mean of ``accept_prob``.
 - **flip_proposals**, **flip_accepts** - counts of proposed and accepted bit flips.
 - **penalty_proposals**, **penalty_accepts** - the same for penalty moves.
 - **map_z** - the highest log-joint state visited so far (the MAP estimate).
 - **map_potential_energy** - minus its log joint.
 - **rng_key** - the key of the next step.
"""


class GridWalk(MCMCKernel):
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

    Examples
    --------
    >>> mcmc = MCMC(GridWalk(), num_warmup=0, num_samples=4000)  # doctest: +SKIP
    >>> mcmc.run(jax.random.key(0), mdp, demonstrations, beta=1.0)  # doctest: +SKIP
    """

    sample_field = "z"

    def __init__(self, model=bicrl_model, flip_ratio: float = 20.0, step_size: float = 1.0, init: str = "all_off"):
        flip_ratio, step_size = validate_move_settings(flip_ratio, step_size)
        init = validate_init_strategy(init)
        self._model = model
        self.flip_ratio = flip_ratio
        self.step_size = step_size
        self.init_strategy = init
        self._sample_fn = None
        self._beta_prior = None

    @property
    def model(self):
        return self._model

    def _log_joint(self, z, warm_start, model_args, model_kwargs):
        """Log joint of ``z`` and the value function solved from ``warm_start``."""
        log_joint, trace = log_density(self._model, model_args, {**model_kwargs, "warm_start": warm_start}, z)
        in_support = jnp.all(trace[PENALTY_SITE]["fn"].support(z[PENALTY_SITE]))
        log_joint = jnp.where(in_support, log_joint, -jnp.inf)
        return log_joint, trace[VALUE_FUNCTION_SITE]["value"]

    def init(self, rng_key, num_warmup, init_params, model_args, model_kwargs):
        self._beta_prior = self._find_beta_prior(model_args, model_kwargs)

        def init_one(rng_key, init_params):
            key_init, key_state = jax.random.split(rng_key)
            if init_params is None:
                init_params = initial_latent_values(key_init, self._model, model_args, model_kwargs, self.init_strategy)
            z = {name: jnp.asarray(value) for name, value in init_params.items()}
            z[CONSTRAINTS_SITE] = z[CONSTRAINTS_SITE].astype(jnp.int32)
            mdp = model_args[0] if model_args else model_kwargs["mdp"]
            cold_start = jnp.zeros(mdp.n_states, mdp.rewards.dtype)
            log_joint, values = self._log_joint(z, cold_start, model_args, model_kwargs)
            zero = jnp.zeros((), jnp.int32)
            return GridWalkState(
                i=zero,
                z=z,
                potential_energy=-log_joint,
                value_function=values,
                accept_prob=jnp.zeros((), log_joint.dtype),
                mean_accept_prob=jnp.zeros((), log_joint.dtype),
                flip_proposals=zero,
                flip_accepts=zero,
                penalty_proposals=zero,
                penalty_accepts=zero,
                map_z=z,
                map_potential_energy=-log_joint,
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
        _check_finite_start(state.potential_energy)
        return state

    def _find_beta_prior(self, model_args, model_kwargs):
        from numpyro import handlers

        traces = []

        def record_trace(rng_key):
            traces.append(handlers.trace(handlers.seed(self._model, rng_key)).get_trace(*model_args, **model_kwargs))
            return 0

        # Abstractly: the sites' kinds and priors are all that is needed, and an eager run of
        # the model would compile value iteration op by op (seconds).
        jax.eval_shape(record_trace, jax.random.key(0))
        trace = traces[0]
        latent = {name for name, site in trace.items() if site["type"] == "sample" and not site["is_observed"]}
        unknown = latent - {CONSTRAINTS_SITE, PENALTY_SITE, CONSTRAINT_PROBABILITY_SITE}
        if unknown or not {CONSTRAINTS_SITE, PENALTY_SITE} <= latent:
            raise ValueError(
                f"GridWalk needs latent sites {CONSTRAINTS_SITE!r} and {PENALTY_SITE!r} "
                f"(and optionally {CONSTRAINT_PROBABILITY_SITE!r}); the model has {sorted(latent)}"
            )
        if CONSTRAINT_PROBABILITY_SITE in latent:
            prior = trace[CONSTRAINT_PROBABILITY_SITE]["fn"]
            if not isinstance(prior, dist.Beta):
                raise ValueError(f"GridWalk needs a Beta prior on {CONSTRAINT_PROBABILITY_SITE!r}")
            return float(prior.concentration1), float(prior.concentration0)
        return None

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

        is_flip = jax.random.uniform(key_move) < self.flip_ratio / (self.flip_ratio + 1.0)
        site = jax.random.randint(key_site, (), 0, n_states)
        flipped = constraints.at[site].set(1 - constraints[site])
        moved_penalty = z[PENALTY_SITE] + self.step_size * jax.random.normal(key_noise, dtype=values.dtype)
        proposal = {
            **z,
            CONSTRAINTS_SITE: jnp.where(is_flip, flipped, constraints),
            PENALTY_SITE: jnp.where(is_flip, z[PENALTY_SITE], moved_penalty),
        }
        proposal_log_joint, proposal_values = self._log_joint(proposal, values, model_args, model_kwargs)
        log_ratio = proposal_log_joint + potential_energy
        log_ratio = jnp.where(jnp.isnan(log_ratio), -jnp.inf, log_ratio)
        accept_prob = jnp.exp(jnp.minimum(log_ratio, 0.0))
        accept = jnp.log(jax.random.uniform(key_accept, dtype=values.dtype)) < log_ratio

        new_z = jax.tree.map(lambda new, old: jnp.where(accept, new, old), proposal, z)
        new_potential = jnp.where(accept, -proposal_log_joint, potential_energy)
        new_values = jnp.where(accept, proposal_values, values)
        is_new_map = new_potential < state.map_potential_energy
        i = state.i + 1
        return GridWalkState(
            i=i,
            z=new_z,
            potential_energy=new_potential,
            value_function=new_values,
            accept_prob=accept_prob,
            mean_accept_prob=state.mean_accept_prob + (accept_prob - state.mean_accept_prob) / i,
            flip_proposals=state.flip_proposals + is_flip,
            flip_accepts=state.flip_accepts + (is_flip & accept),
            penalty_proposals=state.penalty_proposals + ~is_flip,
            penalty_accepts=state.penalty_accepts + (~is_flip & accept),
            map_z=jax.tree.map(lambda new, old: jnp.where(is_new_map, new, old), new_z, state.map_z),
            map_potential_energy=jnp.where(is_new_map, new_potential, state.map_potential_energy),
            rng_key=key_next,
        )

    def postprocess_fn(self, model_args, model_kwargs):
        return lambda z: z

    def get_diagnostics_str(self, state):
        flip_rate = int(state.flip_accepts) / max(int(state.flip_proposals), 1)
        penalty_rate = int(state.penalty_accepts) / max(int(state.penalty_proposals), 1)
        return f"flip acc. {flip_rate:.2f}, penalty acc. {penalty_rate:.2f}"


def _check_finite_start(potential_energy):
    """Refuse a start with zero posterior density, when it can be seen on the host."""
    if isinstance(potential_energy, jax.core.Tracer):
        return
    energies = np.asarray(potential_energy)
    if not np.all(np.isfinite(energies)):
        raise ValueError(
            "init_params: the starting point has zero posterior density or a NaN log joint "
            f"(potential energy {energies.tolist()}); is the penalty inside its prior's support?"
        )
