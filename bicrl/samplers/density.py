"""The model's log joint split into its prior and likelihood parts, from the model trace.

The informed and tempered kernels need the two parts separately: the tempered target is
``prior * likelihood^t``, and the informed kernel caches the neighbours' likelihoods
while the prior of a one-bit change is a closed form. Both parts come from the trace of
the unchanged model (:func:`numpyro.infer.util.compute_log_probs`): the likelihood is the
sum over observed sites (the ``log_likelihood`` factor), the prior the sum over latent
sample sites, so that ``log_prior + log_likelihood`` is exactly the model's log joint.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from numpyro import handlers
from numpyro.infer.util import compute_log_probs

from bicrl.model.bicrl_model import (
    CONSTRAINT_PROBABILITY_SITE,
    CONSTRAINTS_SITE,
    PENALTY_LOCATION_SITE,
    PENALTY_SITE,
    PENALTY_SPREAD_SITE,
    RATIONALITY_SCALE_SITE,
    RATIONALITY_SITE,
    TASK_LOG_LIKELIHOOD_SITE,
    VALUE_FUNCTION_SITE,
)

__all__ = [
    "DensityParts",
    "abstract_trace",
    "bit_log_priors",
    "check_finite_start",
    "evaluate_batch",
    "conjugate_probability",
    "find_beta_prior",
    "penalty_prior_of",
    "propose_penalty",
    "split_log_density",
    "validate_move_settings",
    "validate_penalty_jump",
]


class DensityParts(NamedTuple):
    """The model's log joint at one point, in parts.

    Attributes
    ----------
    log_prior : Array, shape ()
        Sum of the latent sites' log densities; ``-inf`` where a continuous site lies
        outside its support (NumPyro's ``Uniform.log_prob`` does not check).
    log_likelihood : Array, shape ()
        Sum of the observed sites' log densities (the ``log_likelihood`` factor); NaN when
        value iteration did not converge.
    value_function : Array, shape (S,)
        The solved value function (the next warm start).
    bit_log_prior : Array, shape (2, S)
        ``log P(C_s = 0)`` and ``log P(C_s = 1)`` of every bit under the current prior (a
        plate of independent Bernoullis), for the closed-form prior of a bit flip.
    task_log_likelihood : Array, shape (T,), or None
        Each task's share of ``log_likelihood`` with per-task penalties (the model's
        ``task_log_likelihood`` site); None without.
    """

    log_prior: jnp.ndarray
    log_likelihood: jnp.ndarray
    value_function: jnp.ndarray
    bit_log_prior: jnp.ndarray
    task_log_likelihood: jnp.ndarray | None = None


def split_log_density(model, model_args, model_kwargs, params, warm_start) -> DensityParts:
    """Evaluate the model at ``params`` with value iteration warm-started from ``warm_start``.

    Parameters
    ----------
    model : callable
        The BICRL model (or one with the same sites and a ``warm_start`` keyword).
    model_args, model_kwargs
        Its arguments.
    params : dict
        Constrained values of every latent site.
    warm_start : Array, shape (S,)

    Returns
    -------
    DensityParts
    """
    log_probs, trace = compute_log_probs(model, model_args, {**model_kwargs, "warm_start": warm_start}, params)
    dtype = warm_start.dtype
    log_prior = jnp.zeros((), dtype)
    log_likelihood = jnp.zeros((), dtype)
    for name, log_prob in log_probs.items():
        site = trace[name]
        if site["is_observed"]:
            log_likelihood = log_likelihood + log_prob
            continue
        if not site["fn"].support.is_discrete:
            log_prob = jnp.where(jnp.all(site["fn"].support(site["value"])), log_prob, -jnp.inf)
        log_prior = log_prior + log_prob
    bernoulli = trace[CONSTRAINTS_SITE]["fn"]
    n_states = params[CONSTRAINTS_SITE].shape[-1]
    bits = jnp.stack([jnp.zeros(n_states, jnp.int32), jnp.ones(n_states, jnp.int32)])
    bit_log_prior = jnp.broadcast_to(bernoulli.log_prob(bits), (2, n_states)).astype(dtype)
    task_site = trace.get(TASK_LOG_LIKELIHOOD_SITE)
    return DensityParts(
        log_prior,
        log_likelihood,
        trace[VALUE_FUNCTION_SITE]["value"],
        bit_log_prior,
        None if task_site is None else task_site["value"],
    )


def evaluate_batch(model, model_args, model_kwargs, params, warm_starts) -> DensityParts:
    """:func:`split_log_density` of a batch of points in one ``vmap``.

    Kernels that evaluate many points per chain (neighbourhoods, replicas) flatten their
    chains and points into this one batch: a ``vmap`` nested in the chains' ``vmap`` makes
    XLA's CPU gather of the Bellman backup about ten times slower per point.

    Parameters
    ----------
    params : dict
        Every latent site with a leading batch dimension ``(B, ...)``.
    warm_starts : Array, shape (B, S)

    Returns
    -------
    DensityParts
        Each field with the leading dimension ``B``.
    """
    return jax.vmap(lambda point, warm_start: split_log_density(model, model_args, model_kwargs, point, warm_start))(
        params, warm_starts
    )


def bit_log_priors(bit_log_prior, constraints):
    """Change of the log prior when each bit of ``constraints`` is flipped alone.

    ``d[k] = log P(C_k = 1 - c_k) - log P(C_k = c_k)``; exactly antisymmetric
    (flipping back gives ``-d[k]``), which keeps the informed kernel's Metropolis-Hastings
    ratio exact in floating point.

    Parameters
    ----------
    bit_log_prior : Array, shape (2, S)
    constraints : Array, shape (S,), 0/1

    Returns
    -------
    Array, shape (S,)
    """
    log_off, log_on = bit_log_prior[0], bit_log_prior[1]
    return jnp.where(constraints == 1, log_off - log_on, log_on - log_off)


def abstract_trace(model, model_args, model_kwargs):
    """The model's seeded trace, made abstractly (``jax.eval_shape``): its sites and their distributions.

    Nothing is computed: an eager run of the model would draw every site and solve the MDP
    op by op, compiling dozens of small programs (seconds of a cold start). The sites'
    values are tracers of that abstract run, valid only inside it; a distribution whose
    parameters do not depend on other sites has concrete parameters.
    """
    traces = []

    def record_trace(rng_key):
        traces.append(handlers.trace(handlers.seed(model, rng_key)).get_trace(*model_args, **model_kwargs))
        return 0

    jax.eval_shape(record_trace, jax.random.key(0))
    return traces[0]


def find_beta_prior(
    model, model_args, model_kwargs, kernel_name: str, latent_rationality: bool = False, task_penalties: bool = False
):
    """Check the model's latent sites; return ``(a, b)`` of a Beta prior on the shared probability, or None.

    Parameters
    ----------
    latent_rationality : bool
        Whether the kernel can move a latent ``beta`` (a model with a ``beta_prior``), and
        with it a shared ``beta_scale`` (a ``beta_scale_prior``).
    task_penalties : bool
        Whether the kernel can move per-task penalties (a model with a ``task_membership``:
        the latent ``penalty_location`` and ``penalty_spread`` besides ``penalty``).

    Raises
    ------
    ValueError
        If the model lacks ``constraints`` or ``penalty``, has other latent sites, has a
        latent ``beta`` the kernel cannot move, or puts a prior other than Beta on
        ``constraint_probability``.
    """
    # The sites' kinds and priors are all that is needed.
    trace = abstract_trace(model, model_args, model_kwargs)
    latent = {name for name, site in trace.items() if site["type"] == "sample" and not site["is_observed"]}
    if RATIONALITY_SITE in latent:
        if not latent_rationality:
            raise ValueError(
                f"{kernel_name} cannot sample a latent {RATIONALITY_SITE!r} (a beta prior): use the gibbs or "
                "gridwalk sampler, or a fixed beta"
            )
        latent = latent - {RATIONALITY_SITE, RATIONALITY_SCALE_SITE}
    if PENALTY_LOCATION_SITE in latent:
        if not task_penalties:
            raise ValueError(
                f"{kernel_name} cannot sample per-task penalties (a hierarchical penalty prior): use the gibbs "
                "sampler, or one shared penalty"
            )
        latent = latent - {PENALTY_LOCATION_SITE, PENALTY_SPREAD_SITE}
    unknown = latent - {CONSTRAINTS_SITE, PENALTY_SITE, CONSTRAINT_PROBABILITY_SITE}
    if unknown or not {CONSTRAINTS_SITE, PENALTY_SITE} <= latent:
        raise ValueError(
            f"{kernel_name} needs latent sites {CONSTRAINTS_SITE!r} and {PENALTY_SITE!r} "
            f"(and optionally {CONSTRAINT_PROBABILITY_SITE!r}); the model has {sorted(latent)}"
        )
    if CONSTRAINT_PROBABILITY_SITE in latent:
        prior = trace[CONSTRAINT_PROBABILITY_SITE]["fn"]
        if not isinstance(prior, dist.Beta):
            raise ValueError(f"{kernel_name} needs a Beta prior on {CONSTRAINT_PROBABILITY_SITE!r}")
        return float(prior.concentration1), float(prior.concentration0)
    return None


def penalty_prior_of(model, model_args, model_kwargs):
    """The prior distribution of the model's ``penalty`` site (from a seeded trace).

    From :func:`abstract_trace` when the prior's parameters do not depend on other sites; a
    prior built from other sites' draws (per-task penalties, given their location and
    spread) comes from an eager trace, whose draws are concrete.
    """
    prior = abstract_trace(model, model_args, model_kwargs)[PENALTY_SITE]["fn"]
    if not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(prior)):
        return prior
    trace = handlers.trace(handlers.seed(model, jax.random.key(0))).get_trace(*model_args, **model_kwargs)
    return trace[PENALTY_SITE]["fn"]


def validate_move_settings(flip_ratio, step_size) -> tuple[float, float]:
    """Check Grid Walk's move settings (constraint moves per penalty move, penalty step); return them as floats.

    Raises
    ------
    ValueError
        Unless both are finite and > 0.
    """
    flip_ratio = float(flip_ratio)
    step_size = float(step_size)
    if not (np.isfinite(flip_ratio) and flip_ratio > 0):
        raise ValueError(f"flip_ratio must be finite and > 0, got {flip_ratio}")
    if not (np.isfinite(step_size) and step_size > 0):
        raise ValueError(f"step_size must be finite and > 0, got {step_size}")
    return flip_ratio, step_size


def validate_penalty_jump(penalty_jump) -> float:
    """Check the probability that a penalty move is a draw from the prior; return it as a float.

    Raises
    ------
    ValueError
        Unless it lies in [0, 1].
    """
    penalty_jump = float(penalty_jump)
    if not 0.0 <= penalty_jump <= 1.0:  # also refuses nan
        raise ValueError(f"penalty_jump must lie in [0, 1], got {penalty_jump}")
    return penalty_jump


def propose_penalty(rng_key, penalty, step_size: float, penalty_jump: float, prior):
    """A penalty proposal: Grid Walk's Gaussian step, or with probability ``penalty_jump`` a prior draw.

    The prior draw is an independence proposal: where the likelihood barely depends on the
    penalty (the ridge, or a bit pattern the data ignore) it is accepted almost always and
    crosses the whole support at once, where a random walk of step 1 needs hundreds of
    moves. Each of the two proposals is a valid Metropolis-Hastings move on its own, so the
    choice between them (independent of the state) keeps the target.

    Parameters
    ----------
    rng_key : jax.random key
    penalty : Array, shape (...)
    step_size : float
    penalty_jump : float
        In [0, 1]; 0 gives exactly Grid Walk's proposal (from ``rng_key``).
    prior : numpyro Distribution
        The penalty's prior.

    Returns
    -------
    proposal : Array, shape (...)
    log_correction : Array, shape (...)
        ``log q(current | proposal) - log q(proposal | current)``: 0 for the random walk,
        ``log prior(current) - log prior(proposal)`` for a prior draw.
    """
    penalty = jnp.asarray(penalty)
    if penalty_jump == 0.0:
        walked = penalty + step_size * jax.random.normal(rng_key, penalty.shape, penalty.dtype)
        return walked, jnp.zeros_like(penalty)
    key_step, key_jump, key_draw = jax.random.split(rng_key, 3)
    walked = penalty + step_size * jax.random.normal(key_step, penalty.shape, penalty.dtype)
    drawn = jnp.asarray(prior.sample(key_draw, penalty.shape), penalty.dtype)
    jump = jax.random.uniform(key_jump, penalty.shape, penalty.dtype) < penalty_jump
    correction = jnp.where(jump, prior.log_prob(penalty) - prior.log_prob(drawn), 0.0).astype(penalty.dtype)
    return jnp.where(jump, drawn, walked), correction


def conjugate_probability(rng_key, beta_prior, constraints, dtype):
    """Draw ``p | C ~ Beta(a + k, b + S - k)``, the conditional the likelihood does not touch.

    Parameters
    ----------
    rng_key : jax.random key
    beta_prior : (a, b)
    constraints : Array, shape (..., S)
    dtype : floating dtype

    Returns
    -------
    Array, shape (...)
    """
    a, b = beta_prior
    n_states = constraints.shape[-1]
    n_on = jnp.sum(constraints, axis=-1)
    return jax.random.beta(rng_key, a + n_on, b + n_states - n_on, dtype=dtype)


def check_finite_start(potential_energy):
    """Refuse a start with zero posterior density or a NaN log joint, when it can be seen on the host.

    Raises
    ------
    ValueError
        Naming ``init_params``.
    """
    if isinstance(potential_energy, jax.core.Tracer):
        return
    energies = np.asarray(potential_energy)
    if not np.all(np.isfinite(energies)):
        raise ValueError(
            "init_params: the starting point has zero posterior density or a NaN log joint "
            f"(potential energy {energies.tolist()}); is the penalty inside its prior's support?"
        )
