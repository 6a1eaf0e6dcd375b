"""The exact BICRL posterior of a tiny MDP, by enumeration and quadrature.

All ``2^S`` constraint vectors are enumerated; the penalty is integrated with
composite Gauss-Legendre quadrature over its prior's support (the Q function is
piecewise smooth in the penalty, with kinks where the greedy policy changes, so
many short panels beat one high-order rule). With a ``beta_prior`` the rationality is
integrated too, by Gauss-Legendre panels on ``log(beta)`` (the Q values do not depend on
``beta``: one solve per constraint vector and penalty node serves every rationality node).
With one ``beta`` per demonstrator (demonstrations with a demonstrator column) the rule is
the tensor product of that rule over the ``D`` betas; given the bits and the penalty the
betas are independent (each sees its own demonstrator's pairs alone), so that the tensor
rule factorises into ``D`` one-dimensional sums, and costs ``D`` times one, not ``B^D``.
With a hierarchical rationality (a ``beta_scale_prior``: the betas independent given a
shared ``beta_scale``) one more rule on ``log(beta_scale)`` of ``K`` nodes is added: given
the scale the betas still factorise, so the cost is ``K x D`` one-dimensional sums.
Used by the tests as ground truth for every sampler; practical up to about 12 states.

With state-action constraints (``constraint_on="state_action"``) the bits are the ``S * A``
(state, action) pairs; only the bits that a Bernoulli prior leaves free (p neither 0 nor 1,
the same in every prior) are enumerated, the others held at their prior's one value, so
that a small grid with a few free pairs is enumerable.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from jax.scipy.special import betaln, logsumexp

from bicrl.model.bicrl_model import constraint_log_likelihood
from bicrl.model.demonstrations import Demonstrations, validate_demonstrations
from bicrl.model.features import state_constraints, validate_features
from bicrl.model.likelihood import boltzmann_log_likelihood, boltzmann_log_policy, pair_counts
from bicrl.model.mdp import TabularMDP
from bicrl.model.priors import (
    default_constraint_prior,
    default_penalty_prior,
    validate_constraint_prior,
    validate_penalty_prior,
    validate_rationality_prior,
)
from bicrl.model.state_actions import validate_constraint_on

__all__ = ["ExactPosterior", "exact_posterior", "exact_posteriors", "MAX_EXACT_STATES"]

MAX_EXACT_STATES = 14


class ExactPosterior(NamedTuple):
    """Exact posterior summaries.

    Attributes
    ----------
    constraint_marginals : ndarray, shape (S,)
        ``P(C_s = 1 | D)``.
    penalty_mean : float
        ``E[penalty | D]``.
    penalty_sd : float
        Posterior standard deviation of the penalty.
    penalty_grid : ndarray, shape (G,)
        Quadrature nodes.
    penalty_density : ndarray, shape (G,)
        Marginal posterior density of the penalty at the nodes.
    penalty_weights : ndarray, shape (G,)
        Quadrature weights of the nodes (``sum(penalty_density * penalty_weights) == 1``).
    configurations : ndarray, shape (2^S, S), int
        Every constraint vector (row ``i`` is the binary expansion of ``i``, state 0 first).
    configuration_probabilities : ndarray, shape (2^S,)
        ``P(C | D)``.
    constraint_probability_mean : float or None
        ``E[p | D]`` under a hierarchical Beta prior, else None.
    log_evidence : float
        ``log p(D)``.
    rationality_mean, rationality_sd : float, ndarray of shape (n_demonstrators,), or None
        ``E[beta | D]`` and the posterior standard deviation of ``beta`` with a beta prior
        (each demonstrator's, with one beta per demonstrator), else None.
    rationality_scale_mean, rationality_scale_sd : float or None
        ``E[beta_scale | D]`` and its posterior standard deviation with a ``beta_scale_prior``,
        else None.
    """

    constraint_marginals: np.ndarray
    penalty_mean: float
    penalty_sd: float
    penalty_grid: np.ndarray
    penalty_density: np.ndarray
    penalty_weights: np.ndarray
    configurations: np.ndarray
    configuration_probabilities: np.ndarray
    constraint_probability_mean: float | None
    log_evidence: float
    rationality_mean: float | np.ndarray | None = None
    rationality_sd: float | np.ndarray | None = None
    rationality_scale_mean: float | None = None
    rationality_scale_sd: float | None = None


def _penalty_range(prior, penalty_range):
    if penalty_range is not None:
        low, high = (float(value) for value in penalty_range)
    else:
        low = float(np.asarray(getattr(prior.support, "lower_bound", -np.inf)))
        high = float(np.asarray(prior.support.upper_bound))
        if not np.isfinite(low):
            try:
                low = float(prior.icdf(jnp.asarray(1e-12)))
            except (NotImplementedError, AttributeError):
                low = -np.inf
        if not np.isfinite(low):
            raise ValueError("penalty_range is needed: the penalty prior's support is unbounded below")
    if not (np.isfinite(low) and np.isfinite(high) and low < high):
        raise ValueError(f"penalty_range must be finite with low < high, got ({low}, {high})")
    return low, high


def _quadrature(low, high, n_panels, panel_order):
    nodes, weights = np.polynomial.legendre.leggauss(panel_order)
    edges = np.linspace(low, high, n_panels + 1)
    half_width = np.diff(edges) / 2.0
    centres = (edges[:-1] + edges[1:]) / 2.0
    grid = (centres[:, None] + half_width[:, None] * nodes[None, :]).ravel()
    grid_weights = (half_width[:, None] * weights[None, :]).ravel()
    return grid, grid_weights


def _log_prior_configurations(prior, configurations):
    """``log P(C)`` of every configuration, shape (2^S,), and E[p | C] for a Beta prior."""
    n_states = configurations.shape[1]
    n_on = configurations.sum(axis=1)
    if isinstance(prior, dist.Beta):
        a, b = float(prior.concentration1), float(prior.concentration0)
        log_prior = betaln(a + n_on, b + n_states - n_on) - betaln(a, b)
        return np.asarray(log_prior), (a + n_on) / (a + b + n_states)
    probs = np.broadcast_to(np.asarray(prior.probs, dtype=np.float64), (n_states,))
    with np.errstate(divide="ignore"):
        log_on, log_off = np.log(probs), np.log1p(-probs)
    # log(0) = -inf already excludes a bit on where p = 0 (or off where p = 1).
    log_prior = np.where(configurations == 1, log_on, log_off)
    return log_prior.sum(axis=1), None


def exact_posterior(
    mdp: TabularMDP,
    demonstrations: Demonstrations,
    beta: float = 1.0,
    penalty_prior=None,
    constraint_prior=None,
    penalty_range=None,
    n_panels: int = 40,
    panel_order: int = 8,
    *,
    beta_prior=None,
    beta_range=None,
    n_beta_panels: int = 16,
    features=None,
    constraint_on: str = "state",
    beta_scale_prior=None,
    scale_range=None,
    n_scale_panels: int = 16,
) -> ExactPosterior:
    """Compute the BICRL posterior exactly (up to quadrature and solver tolerance).

    Parameters
    ----------
    mdp : TabularMDP
        At most :data:`MAX_EXACT_STATES` states.
    demonstrations : Demonstrations
    beta, penalty_prior, constraint_prior
        As in :func:`~bicrl.model.bicrl_model`.
    penalty_range : (low, high), optional
        Integration range of the penalty; by default the prior's support (or its
        1e-12 quantile when the support is unbounded below).
    n_panels, panel_order : int
        Composite Gauss-Legendre rule: ``n_panels`` panels of ``panel_order`` nodes.
    beta_prior : numpyro Distribution, optional
        A prior of a latent rationality, as in :func:`~bicrl.model.bicrl_model` (``beta`` is
        then ignored); its posterior moments are ``rationality_mean`` and ``rationality_sd``.
        With demonstrations that have a demonstrator column, one independent ``beta`` per
        demonstrator, integrated on the tensor grid of the rule below (moments of shape (D,)).
    beta_range : (low, high), optional
        Integration range of ``beta`` (0 < low < high); by default the prior's 1e-6 and
        1 - 1e-6 quantiles (within its support).
    n_beta_panels : int
        Panels of ``panel_order`` nodes on ``log(beta)``.
    features : array, shape (S, K), 0/1, optional
        Feature constraints (:func:`~bicrl.model.bicrl_model`): the ``2^K`` feature bit
        vectors are enumerated (K at most :data:`MAX_EXACT_STATES`, any number of states),
        and ``constraint_marginals`` and ``configurations`` are over features. Not with a
        ``beta_prior``.
    constraint_on : {"state", "state_action"}
        ``"state_action"``: the bits are the ``S * A`` (state, action) pairs, state-major
        (:func:`~bicrl.model.bicrl_model`), and ``constraint_marginals`` and
        ``configurations`` are over them. Only the bits free under the constraint prior
        are enumerated (at most :data:`MAX_EXACT_STATES`): a Bernoulli p of 0 or 1 pins a
        bit. Not with ``features`` or a ``beta_prior``.
    beta_scale_prior : numpyro Distribution, optional
        A hierarchical rationality, as in :func:`~bicrl.model.bicrl_model` (needs ``beta_prior``
        and a demonstrator column): ``beta_scale`` is integrated by a rule on its log, and
        each ``beta_d`` on the rule above with density ``beta_prior(beta_d / s) / s`` given
        the scale ``s``; its moments are ``rationality_scale_mean`` and ``rationality_scale_sd``.
        The default ``beta_range`` is then the prior's range times ``scale_range``'s.
    scale_range : (low, high), optional
        Integration range of ``beta_scale`` (0 < low < high); by default the scale prior's
        1e-6 and 1 - 1e-6 quantiles.
    n_scale_panels : int
        Panels of ``panel_order`` nodes on ``log(beta_scale)``.

    Returns
    -------
    ExactPosterior

    Raises
    ------
    ValueError
        On too many states, bad priors or demonstrations.
    """
    (posterior,) = exact_posteriors(
        mdp,
        demonstrations,
        beta,
        penalty_prior,
        [constraint_prior],
        penalty_range,
        n_panels,
        panel_order,
        beta_prior=beta_prior,
        beta_range=beta_range,
        n_beta_panels=n_beta_panels,
        features=features,
        constraint_on=constraint_on,
        beta_scale_prior=beta_scale_prior,
        scale_range=scale_range,
        n_scale_panels=n_scale_panels,
    )
    return posterior


def exact_posteriors(
    mdp: TabularMDP,
    demonstrations: Demonstrations,
    beta: float = 1.0,
    penalty_prior=None,
    constraint_priors=(None,),
    penalty_range=None,
    n_panels: int = 40,
    panel_order: int = 8,
    *,
    beta_prior=None,
    beta_range=None,
    n_beta_panels: int = 16,
    features=None,
    constraint_on: str = "state",
    beta_scale_prior=None,
    scale_range=None,
    n_scale_panels: int = 16,
) -> list[ExactPosterior]:
    """:func:`exact_posterior` under each of several constraint priors, sharing one likelihood table.

    The ``2^S x G`` table of log-likelihoods is the whole cost; the priors only reweight it.

    Parameters
    ----------
    constraint_priors : sequence of numpyro Distribution or None
        None means the default prior.
    mdp, demonstrations, beta, penalty_prior, penalty_range, n_panels, panel_order
    beta_prior, beta_range, n_beta_panels, features, constraint_on, beta_scale_prior, scale_range, n_scale_panels
        As in :func:`exact_posterior`.

    Returns
    -------
    list of ExactPosterior
        One per prior, in order.
    """
    constraint_on = validate_constraint_on(constraint_on, features)
    state_action = constraint_on == "state_action"
    if state_action and beta_prior is not None:
        raise ValueError("constraint_on: exact enumeration of state-action bits with a beta_prior is not implemented")
    if features is not None:
        features = validate_features(features, mdp.n_states)
        if features.shape[1] > MAX_EXACT_STATES:
            raise ValueError(
                f"features has {features.shape[1]} columns; exact enumeration allows at most {MAX_EXACT_STATES}"
            )
        if beta_prior is not None:
            raise ValueError("features: exact enumeration with a beta_prior is not implemented")
    elif not state_action and mdp.n_states > MAX_EXACT_STATES:
        raise ValueError(f"mdp has {mdp.n_states} states; exact enumeration allows at most {MAX_EXACT_STATES}")
    demonstrations = validate_demonstrations(demonstrations, mdp)
    scale = None
    if beta_scale_prior is not None:
        if beta_prior is None or demonstrations.demonstrator_names is None:
            raise ValueError("beta_scale_prior needs a beta_prior and demonstrations with a demonstrator column")
        scale = _ScaleRule(
            validate_rationality_prior(beta_scale_prior, "beta_scale_prior"), scale_range, n_scale_panels
        )
    penalty_prior = validate_penalty_prior(default_penalty_prior() if penalty_prior is None else penalty_prior)
    constraint_priors = [
        validate_constraint_prior(default_constraint_prior() if prior is None else prior) for prior in constraint_priors
    ]
    low, high = _penalty_range(penalty_prior, penalty_range)
    grid, grid_weights = _quadrature(low, high, n_panels, panel_order)

    # One bit per state, one per feature, or one per (state, action) (those left free only).
    if state_action:
        configurations = _free_bit_configurations(mdp.n_states * mdp.n_actions, constraint_priors)
    else:
        n_bits = mdp.n_states if features is None else features.shape[1]
        configurations = (np.arange(2**n_bits)[:, None] >> np.arange(n_bits)[None, :]) & 1
    dtype = mdp.rewards.dtype
    log_prior_penalty = np.asarray(penalty_prior.log_prob(jnp.asarray(grid, dtype)), dtype=np.float64)

    if beta_prior is not None:
        return _posteriors_over_rationality(
            mdp,
            demonstrations,
            configurations,
            grid,
            grid_weights,
            log_prior_penalty,
            constraint_priors,
            validate_rationality_prior(beta_prior),
            beta_range,
            n_beta_panels,
            panel_order,
            scale,
        )

    def log_likelihood(constraints, penalty):
        if features is not None:
            constraints = state_constraints(features, constraints)
        if state_action:
            constraints = constraints.reshape(mdp.n_states, mdp.n_actions)
        return constraint_log_likelihood(mdp, demonstrations, constraints, penalty, beta)[0]

    over_penalties = jax.vmap(log_likelihood, in_axes=(None, 0))
    table = jax.jit(
        lambda configs, penalties: jax.lax.map(lambda c: over_penalties(c, penalties), configs, batch_size=32)
    )
    log_likelihoods = np.asarray(table(jnp.asarray(configurations, jnp.int32), jnp.asarray(grid, dtype)), np.float64)
    if np.any(np.isnan(log_likelihoods)):
        raise ValueError("value iteration did not converge for some configuration")
    return [
        _posterior_from_table(
            configurations,
            log_likelihoods,
            log_prior_penalty,
            grid,
            grid_weights,
            *_log_prior_configurations(prior, configurations),
        )
        for prior in constraint_priors
    ]


def _free_bit_configurations(n_bits: int, constraint_priors) -> np.ndarray:
    """Every value of the bits no prior pins, the pinned ones at their one value: shape (2^F, n_bits).

    A bit is pinned when every prior is a Bernoulli whose p there is the same 0 or 1 (a
    configuration with it at the other value has prior 0); a Beta prior pins none.

    Raises
    ------
    ValueError
        If more than :data:`MAX_EXACT_STATES` bits are free.
    """
    pinned_value = None
    for prior in constraint_priors:
        if not isinstance(prior, dist.BernoulliProbs):
            pinned_value = np.full(n_bits, np.nan)
            break
        probs = np.broadcast_to(np.asarray(prior.probs, dtype=np.float64), (n_bits,))
        value = np.where((probs == 0) | (probs == 1), probs, np.nan)
        pinned_value = value if pinned_value is None else np.where(pinned_value == value, value, np.nan)
    free = np.flatnonzero(np.isnan(pinned_value))
    if free.size > MAX_EXACT_STATES:
        raise ValueError(
            f"constraint_on: {free.size} state-action bits are free under the constraint prior; exact enumeration "
            f"allows at most {MAX_EXACT_STATES} (pin the others with a Bernoulli p of 0 or 1)"
        )
    configurations = np.broadcast_to(np.nan_to_num(pinned_value), (2**free.size, n_bits)).astype(np.int64)
    configurations[:, free] = (np.arange(2**free.size)[:, None] >> np.arange(free.size)[None, :]) & 1
    return configurations


def _posterior_from_table(
    configurations, log_likelihoods, log_prior_penalty, grid, grid_weights, log_prior_configurations,
    probability_given_configuration,
) -> ExactPosterior:  # fmt: skip
    """Normalise ``prior x likelihood`` over configurations (rows) and quadrature nodes (columns)."""
    log_joint = (
        log_prior_configurations[:, None] + log_prior_penalty[None, :] + log_likelihoods + np.log(grid_weights)[None, :]
    )
    log_evidence = float(logsumexp(log_joint))
    weights = np.exp(log_joint - log_evidence)
    configuration_probabilities = weights.sum(axis=1)
    penalty_mass = weights.sum(axis=0)
    penalty_mean = float(np.sum(penalty_mass * grid))
    penalty_sd = float(np.sqrt(max(np.sum(penalty_mass * grid**2) - penalty_mean**2, 0.0)))
    probability_mean = None
    if probability_given_configuration is not None:
        probability_mean = float(np.sum(configuration_probabilities * probability_given_configuration))
    return ExactPosterior(
        constraint_marginals=configuration_probabilities @ configurations,
        penalty_mean=penalty_mean,
        penalty_sd=penalty_sd,
        penalty_grid=grid,
        penalty_density=penalty_mass / grid_weights,
        penalty_weights=grid_weights,
        configurations=configurations,
        configuration_probabilities=configuration_probabilities,
        constraint_probability_mean=probability_mean,
        log_evidence=log_evidence,
    )


def _log_rationality_range(prior, beta_range):
    """``(log low, log high)`` of the rationality's integration range (see :func:`exact_posterior`)."""
    if beta_range is not None:
        low, high = (float(value) for value in beta_range)
    else:
        try:
            low, high = (float(value) for value in prior.icdf(jnp.asarray([1e-6, 1.0 - 1e-6])))
        except (NotImplementedError, AttributeError, ImportError) as error:
            raise ValueError(f"beta_range is needed: the beta prior {type(prior).__name__} has no icdf") from error
        low = max(low, float(np.asarray(getattr(prior.support, "lower_bound", 0.0))))
        high = min(high, float(np.asarray(getattr(prior.support, "upper_bound", np.inf))))
    if not (np.isfinite(low) and np.isfinite(high) and 0.0 < low < high):
        raise ValueError(f"beta_range must be finite with 0 < low < high, got ({low}, {high})")
    return np.log(low), np.log(high)


class _ScaleRule(NamedTuple):
    """A hierarchical rationality's scale: its prior and the settings of its rule on ``log(beta_scale)``."""

    prior: dist.Distribution
    scale_range: tuple | None
    n_panels: int


def _rationality_rule(
    beta_prior, beta_range, n_beta_panels, panel_order, dtype, log_range=None
) -> tuple[np.ndarray, np.ndarray]:
    """The nodes ``beta`` (B,) of the rule on ``log(beta)`` and their log weights times the prior's density there.

    The density of ``log(beta)`` is ``prior(beta) * beta``. ``log_range`` replaces the range
    of ``log(beta)`` that ``beta_range`` and the prior give. With ``beta_prior`` None the
    measure has no prior: ``log beta + log w``.
    """
    if log_range is None:
        log_range = _log_rationality_range(beta_prior, beta_range)
    log_betas, log_beta_weights = _quadrature(*log_range, n_beta_panels, panel_order)
    betas = np.exp(log_betas)
    log_measure = log_betas + np.log(log_beta_weights)
    if beta_prior is None:
        return betas, log_measure
    return betas, np.asarray(beta_prior.log_prob(jnp.asarray(betas, dtype)), np.float64) + log_measure


def _posteriors_over_rationality(
    mdp, demonstrations, configurations, grid, grid_weights, log_prior_penalty, constraint_priors, beta_prior,
    beta_range, n_beta_panels, panel_order, scale=None,
) -> list[ExactPosterior]:  # fmt: skip
    """:func:`exact_posteriors` with ``beta`` latent: a ``2^S x G x B`` table, ``B`` nodes on ``log(beta)``.

    The rationality is integrated out of the table first (``log p(D | C, r_p)``), so that the
    constraint and penalty summaries come from :func:`_posterior_from_table` as without it;
    ``E[beta]`` and its sd come from the full table. With a demonstrator column the table
    is ``2^S x G x B x D`` (each demonstrator's pairs at each node): the tensor rule over
    the ``D`` betas, factorised (see the module docstring).
    """
    if demonstrations.demonstrator_names is not None:
        return _posteriors_over_demonstrator_rationalities(
            mdp, demonstrations, configurations, grid, grid_weights, log_prior_penalty, constraint_priors,
            beta_prior, beta_range, n_beta_panels, panel_order, scale,
        )  # fmt: skip
    dtype = mdp.rewards.dtype
    betas, log_beta_measure = _rationality_rule(beta_prior, beta_range, n_beta_panels, panel_order, dtype)

    def log_likelihoods(constraints, penalty, beta_nodes):
        # beta = 1 is a placeholder: only the solve (the Q values) is kept, shared by every beta node.
        solution = constraint_log_likelihood(mdp, demonstrations, constraints, penalty, 1.0)[1]
        values = jax.vmap(lambda b: boltzmann_log_likelihood(solution.q_values, demonstrations, b))(beta_nodes)
        return jnp.where(solution.converged, values, jnp.nan)

    over_penalties = jax.vmap(log_likelihoods, in_axes=(None, 0, None))
    table = jax.jit(
        lambda configs, penalties, beta_nodes: jax.lax.map(
            lambda c: over_penalties(c, penalties, beta_nodes), configs, batch_size=32
        )
    )
    log_likelihood = np.asarray(
        table(jnp.asarray(configurations, jnp.int32), jnp.asarray(grid, dtype), jnp.asarray(betas, dtype)),
        np.float64,
    )
    if np.any(np.isnan(log_likelihood)):
        raise ValueError("value iteration did not converge for some configuration")
    # p(D | C, r_p) = integral of p(D | C, r_p, beta) p(beta) dbeta, by the rule on log(beta).
    marginal = np.asarray(logsumexp(log_likelihood + log_beta_measure[None, None, :], axis=2))
    posteriors = []
    for prior in constraint_priors:
        log_prior_configurations, probability_given_configuration = _log_prior_configurations(prior, configurations)
        posterior = _posterior_from_table(
            configurations,
            marginal,
            log_prior_penalty,
            grid,
            grid_weights,
            log_prior_configurations,
            probability_given_configuration,
        )
        log_joint = (
            log_prior_configurations[:, None, None]
            + (log_prior_penalty + np.log(grid_weights))[None, :, None]
            + log_likelihood
            + log_beta_measure[None, None, :]
        )
        beta_mass = np.exp(log_joint - posterior.log_evidence).sum(axis=(0, 1))
        mean = float(np.sum(beta_mass * betas))
        sd = float(np.sqrt(max(np.sum(beta_mass * betas**2) - mean**2, 0.0)))
        posteriors.append(posterior._replace(rationality_mean=mean, rationality_sd=sd))
    return posteriors


def _posteriors_over_demonstrator_rationalities(
    mdp, demonstrations, configurations, grid, grid_weights, log_prior_penalty, constraint_priors, beta_prior,
    beta_range, n_beta_panels, panel_order, scale=None,
) -> list[ExactPosterior]:  # fmt: skip
    """:func:`_posteriors_over_rationality` with one ``beta`` per demonstrator (a tensor rule over the D betas).

    ``p(D | C, r_p) = prod_d integral p(D_d | C, r_p, beta_d) p(beta_d) dbeta_d``: the
    tensor product rule over ``(beta_1, ..., beta_D)`` of ``B`` nodes each equals this
    product of ``D`` one-dimensional rules, and so do its moments of each ``beta_d``. With a
    ``scale`` (:class:`_ScaleRule`) see :func:`_posteriors_given_rationality_scale`.
    """
    dtype = mdp.rewards.dtype
    log_range = None
    if scale is not None:
        log_scale_range = _log_rationality_range(scale.prior, scale.scale_range)
        if beta_range is None:
            # Given the scale s, beta_d / s follows beta_prior: beta_d ranges over its range times s's.
            log_range = tuple(np.add(_log_rationality_range(beta_prior, None), log_scale_range))
    # With a scale the prior of beta_d depends on it: the rule's measure then comes without a prior.
    betas, log_beta_measure = _rationality_rule(
        None if scale is not None else beta_prior, beta_range, n_beta_panels, panel_order, dtype, log_range
    )
    counts = pair_counts(demonstrations, mdp.n_states, mdp.n_actions, dtype, by_demonstrator=True).counts

    def log_likelihoods(constraints, penalty, beta_nodes):
        # One solve per (C, r_p) serves every node and demonstrator (beta = 1 is a placeholder).
        solution = constraint_log_likelihood(mdp, demonstrations, constraints, penalty, 1.0)[1]

        def per_demonstrator(beta_node):
            log_policy = boltzmann_log_policy(solution.q_values, beta_node)
            return jnp.sum(jnp.where(counts > 0, counts * log_policy[None], 0.0), axis=(1, 2))

        return jnp.where(solution.converged, jax.vmap(per_demonstrator)(beta_nodes), jnp.nan)  # (B, D)

    over_penalties = jax.vmap(log_likelihoods, in_axes=(None, 0, None))
    table = jax.jit(
        lambda configs, penalties, beta_nodes: jax.lax.map(
            lambda c: over_penalties(c, penalties, beta_nodes), configs, batch_size=32
        )
    )
    log_likelihood = np.asarray(
        table(jnp.asarray(configurations, jnp.int32), jnp.asarray(grid, dtype), jnp.asarray(betas, dtype)),
        np.float64,
    )  # (2^S, G, B, D)
    if np.any(np.isnan(log_likelihood)):
        raise ValueError("value iteration did not converge for some configuration")
    if scale is not None:
        scales, log_scale_measure = _rationality_rule(
            scale.prior, None, scale.n_panels, panel_order, dtype, log_scale_range
        )
        return _posteriors_given_rationality_scale(
            log_likelihood, betas, log_beta_measure,
            beta_prior, scales, log_scale_measure, configurations, grid, grid_weights, log_prior_penalty,
            constraint_priors, dtype,
        )  # fmt: skip
    weighted = log_likelihood + log_beta_measure[None, None, :, None]
    per_demonstrator_marginal = np.asarray(logsumexp(weighted, axis=2))  # (2^S, G, D)
    marginal = per_demonstrator_marginal.sum(axis=2)
    posteriors = []
    for prior in constraint_priors:
        log_prior_configurations, probability_given_configuration = _log_prior_configurations(prior, configurations)
        posterior = _posterior_from_table(
            configurations, marginal, log_prior_penalty, grid, grid_weights, log_prior_configurations,
            probability_given_configuration,
        )  # fmt: skip
        # The joint of (C, r_p, beta_d), the other demonstrators' betas integrated out.
        log_joint = (
            (log_prior_configurations[:, None] + log_prior_penalty[None, :] + np.log(grid_weights)[None, :])[
                :, :, None, None
            ]
            + (marginal[:, :, None] - per_demonstrator_marginal)[:, :, None, :]
            + weighted
        )
        beta_mass = np.exp(log_joint - posterior.log_evidence).sum(axis=(0, 1))  # (B, D)
        mean = beta_mass.T @ betas
        sd = np.sqrt(np.maximum(beta_mass.T @ betas**2 - mean**2, 0.0))
        posteriors.append(posterior._replace(rationality_mean=mean, rationality_sd=sd))
    return posteriors


def _posteriors_given_rationality_scale(
    log_likelihood, betas, log_beta_nodes, beta_prior, scales, log_scale_measure, configurations, grid, grid_weights,
    log_prior_penalty, constraint_priors, dtype,
) -> list[ExactPosterior]:  # fmt: skip
    """The posteriors of :func:`_posteriors_over_demonstrator_rationalities` under a hierarchical rationality.

    ``p(D | C, r_p) = integral p(s) prod_d [integral p(D_d | C, r_p, beta_d) p(beta_d | s)
    dbeta_d] ds``, ``p(beta_d | s) = beta_prior(beta_d / s) / s``: for each of the ``K``
    scale nodes the ``D`` one-dimensional rules of the betas, in a loop over the nodes (the
    full ``2^S x G x K x B x D`` table would not fit in memory for a 3 x 3 grid).

    Parameters
    ----------
    log_likelihood : ndarray, shape (2^S, G, B, D)
        Each demonstrator's log likelihood at each configuration, penalty node and beta node.
    betas : ndarray, shape (B,)
    log_beta_nodes : ndarray, shape (B,)
        ``log beta + log w`` of the rule on ``log(beta)`` (the measure without a prior).
    scales, log_scale_measure : ndarray, shape (K,)
        The scale's nodes and ``log p(s) + log s + log w`` there.
    """
    # log p(beta_j | s_k) + log beta_j + log w_j, -inf where beta_j / s_k leaves the prior's support.
    ratio = jnp.asarray(betas[None, :] / scales[:, None], dtype)
    conditional = (
        np.where(
            np.asarray(beta_prior.support(ratio)),
            np.asarray(beta_prior.log_prob(ratio), np.float64) - np.log(scales)[:, None],
            -np.inf,
        )
        + log_beta_nodes[None, :]
    )  # (K, B)
    # Each demonstrator's likelihood with their beta integrated out, given each scale node: (2^S, G, K, D).
    per_demonstrator = np.stack(
        [logsumexp(log_likelihood + row[None, None, :, None], axis=2) for row in conditional], axis=2
    )
    given_scale = per_demonstrator.sum(axis=3)  # (2^S, G, K)
    marginal = np.asarray(logsumexp(given_scale + log_scale_measure[None, None, :], axis=2))
    posteriors = []
    for prior in constraint_priors:
        log_prior_configurations, probability_given_configuration = _log_prior_configurations(prior, configurations)
        posterior = _posterior_from_table(
            configurations, marginal, log_prior_penalty, grid, grid_weights, log_prior_configurations,
            probability_given_configuration,
        )  # fmt: skip
        log_prefix = (
            log_prior_configurations[:, None] + log_prior_penalty[None, :] + np.log(grid_weights)[None, :]
        ) - posterior.log_evidence
        scale_mass = np.exp(log_prefix[:, :, None] + given_scale + log_scale_measure[None, None, :]).sum(axis=(0, 1))
        scale_mean = float(scale_mass @ scales)
        scale_sd = float(np.sqrt(max(scale_mass @ scales**2 - scale_mean**2, 0.0)))
        # The joint of (C, r_p, s, beta_d), the other demonstrators' betas integrated out.
        beta_mass = np.zeros(log_likelihood.shape[2:])  # (B, D)
        for k, row in enumerate(conditional):
            others = (
                log_prefix[:, :, None] + log_scale_measure[k] + given_scale[:, :, k, None] - per_demonstrator[:, :, k]
            )
            beta_mass += np.exp(others[:, :, None, :] + log_likelihood + row[None, None, :, None]).sum(axis=(0, 1))
        mean = beta_mass.T @ betas
        sd = np.sqrt(np.maximum(beta_mass.T @ betas**2 - mean**2, 0.0))
        posteriors.append(
            posterior._replace(
                rationality_mean=mean,
                rationality_sd=sd,
                rationality_scale_mean=scale_mean,
                rationality_scale_sd=scale_sd,
            )  # fmt: skip
        )
    return posteriors
