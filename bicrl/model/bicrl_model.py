"""The BICRL probabilistic program (paper, Section 2.2).

Latent sites
------------
``constraints`` : int32, shape (S,), one Bernoulli per state inside ``plate("state")``
    (a plate rather than ``.to_event``, so that NumPyro's DiscreteHMCGibbs and MixedHMC
    accept the site). With ``features`` (S, K) it is one bit per feature instead, shape
    (K,) inside ``plate("feature")``, and a state is constrained when any of its
    constrained features is present (:func:`~bicrl.model.features.state_constraints`).
    With ``constraint_on="state_action"`` it is one bit per (state, action), shape (S * A,),
    state-major, inside ``plate("state_action")``: a constrained action's reward is the
    penalty (:mod:`bicrl.model.state_actions`).
``penalty`` : float, shape () or (T,)
    The reward ``r_p <= 0`` that replaces a constraint state's nominal reward. With a
    ``task_membership`` (several tasks with per-task penalties, :mod:`~bicrl.model.tasks`)
    one per task inside ``plate("task", T)``: a constrained state of task ``t`` gets
    ``penalty[t]``, and given the two sites below each is an independent
    ``TruncatedNormal(penalty_location, penalty_spread, high=0)``
    (:func:`~bicrl.model.priors.task_penalty_prior`).
``penalty_location``, ``penalty_spread`` : float, shape ()
    Only with a ``task_membership``: the hierarchical prior's location (prior
    ``penalty_prior``) and spread (prior ``penalty_spread_prior``) of the tasks' penalties.
``constraint_probability`` : float, shape ()
    Only with a hierarchical ``Beta(a, b)`` constraint prior: the shared p.
``beta`` : float, shape () or (D,)
    Only with a ``beta_prior``: the demonstrator's rationality, learnt instead of fixed;
    with per-demonstrator data (a demonstrator column, or pair counts of shape (D, S, A))
    one per demonstrator, independent draws of the prior inside ``plate("demonstrator")``.
``beta_scale`` : float, shape ()
    Only with a ``beta_scale_prior`` (a hierarchical rationality, per-demonstrator data):
    the demonstrators' shared scale; given it, each ``beta_d / beta_scale`` is an
    independent draw of ``beta_prior``.

The Boltzmann log-likelihood enters as ``numpyro.factor("log_likelihood", ...)``.
When value iteration fails to converge the factor is NaN, so that every sampler
rejects (or flags) that point instead of trusting a wrong Q.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist

from bicrl.model.demonstrations import Demonstrations
from bicrl.model.features import FEATURE_DIM, state_constraints
from bicrl.model.implicit_planning import value_iteration_implicit
from bicrl.model.lean_beta import lean_beta
from bicrl.model.likelihood import boltzmann_log_likelihood, boltzmann_task_log_likelihoods, n_demonstrators_of
from bicrl.model.mdp import TabularMDP
from bicrl.model.planning import DEFAULT_MAX_ITERATIONS, constrained_rewards
from bicrl.model.priors import (
    default_constraint_prior,
    default_penalty_prior,
    default_penalty_spread_prior,
    scaled_rationality_prior,
    task_penalty_prior,
    validate_constraint_prior,
    validate_penalty_prior,
    validate_rationality_prior,
    validate_spread_prior,
)
from bicrl.model.state_actions import (
    STATE_ACTION_DIM,
    constrained_action_rewards,
    n_constraint_bits,
    validate_constraint_on,
)

__all__ = [
    "bicrl_model",
    "bicrl_prior",
    "constraint_log_likelihood",
    "CONSTRAINTS_SITE",
    "PENALTY_SITE",
    "PENALTY_LOCATION_SITE",
    "PENALTY_SPREAD_SITE",
    "TASK_DIM",
    "TASK_LOG_LIKELIHOOD_SITE",
    "CONSTRAINT_PROBABILITY_SITE",
    "DEMONSTRATOR_DIM",
    "RATIONALITY_SITE",
    "RATIONALITY_SCALE_SITE",
    "VALUE_FUNCTION_SITE",
]

CONSTRAINTS_SITE = "constraints"
PENALTY_SITE = "penalty"
CONSTRAINT_PROBABILITY_SITE = "constraint_probability"
RATIONALITY_SITE = "beta"
# The shared scale of the demonstrators' betas under a hierarchical rationality prior.
RATIONALITY_SCALE_SITE = "beta_scale"
# The plate of per-demonstrator rationalities: ArviZ names the dim of ``beta`` after it.
DEMONSTRATOR_DIM = "demonstrator"
LOG_LIKELIHOOD_SITE = "log_likelihood"
# Per-task penalties: the hierarchical prior's two sites, the plate of the penalties (ArviZ
# names the dim of ``penalty`` after it) and the per-task log likelihoods the Gibbs kernel reads.
PENALTY_LOCATION_SITE = "penalty_location"
PENALTY_SPREAD_SITE = "penalty_spread"
TASK_DIM = "task"
TASK_LOG_LIKELIHOOD_SITE = "task_log_likelihood"
VALUE_FUNCTION_SITE = "value_function"


def constraint_log_likelihood(
    mdp: TabularMDP,
    demonstrations: Demonstrations,
    constraints,
    penalty,
    beta,
    warm_start=None,
    tolerance: float | None = None,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
):
    """Boltzmann log-likelihood of ``demonstrations`` under the constrained MDP ``M_{C, r_p}``.

    The likelihood of the model's factor, also used by the exact enumeration.

    Parameters
    ----------
    mdp : TabularMDP
    demonstrations : Demonstrations
    constraints : Array, shape (S,) or (S, A), 0/1
        One bit per state, or one per (state, action) (a constrained action's reward is
        then the penalty, :func:`~bicrl.model.state_actions.constrained_action_rewards`).
    penalty : Array, shape () or (S,)
        One penalty, or one per state (per-task penalties, each state its task's).
    beta : float
    warm_start, tolerance, max_iterations
        As in :func:`bicrl_model`.

    Returns
    -------
    log_likelihood : Array, shape ()
        NaN when value iteration did not converge (so that no sampler trusts a wrong Q).
    solution : ValueIterationResult
    """
    if constraints.ndim == 2:
        rewards = constrained_action_rewards(mdp.rewards, constraints, penalty)
    else:
        rewards = constrained_rewards(mdp.rewards, constraints, penalty)
    solution = value_iteration_implicit(mdp, rewards, warm_start, tolerance=tolerance, max_iterations=max_iterations)
    log_likelihood = boltzmann_log_likelihood(solution.q_values, demonstrations, beta)
    return jnp.where(solution.converged, log_likelihood, jnp.nan), solution


def bicrl_model(
    mdp: TabularMDP,
    demonstrations: Demonstrations,
    beta=1.0,
    penalty_prior: dist.Distribution | None = None,
    constraint_prior: dist.Distribution | None = None,
    warm_start=None,
    tolerance: float | None = None,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    beta_prior: dist.Distribution | None = None,
    features=None,
    constraint_on: str = "state",
    beta_scale_prior: dist.Distribution | None = None,
    task_membership=None,
    penalty_spread_prior: dist.Distribution | None = None,
):
    """BICRL: a posterior over constraint states and penalty given demonstrations.

    Parameters
    ----------
    mdp : TabularMDP
        The nominal MDP (its ``rewards`` are the nominal rewards ``R``).
    demonstrations : Demonstrations
        State-action pairs, ``(N,)`` each.
    beta : float
        Boltzmann rationality of the demonstrator (ignored when ``beta_prior`` is given); with
        per-demonstrator data, every demonstrator's (one shared, known rationality).
    penalty_prior : numpyro Distribution, optional
        Prior of ``penalty``; its support must lie in ``(-inf, 0]``. Default ``Uniform(-30, 0)``.
    constraint_prior : numpyro Distribution, optional
        ``Bernoulli(p)`` (p scalar or shape (S,)) for independent bits, or ``Beta(a, b)``
        for a shared, latent ``constraint_probability``. Default ``Beta(1, 9)``
        (:func:`~bicrl.model.priors.default_constraint_prior`, the command line's too); the
        paper's ``Bernoulli(0.5)`` is :func:`~bicrl.model.priors.paper_constraint_prior`.
    warm_start : Array, shape (S,), optional
        Initial value function for value iteration. It changes nothing but speed (up to
        the solver tolerance). When given, the solved value function is recorded as the
        deterministic site ``value_function`` so that a kernel can carry it forward.
    tolerance, max_iterations
        Passed to :func:`~bicrl.model.implicit_planning.value_iteration_implicit` (the same
        forward solve as :func:`~bicrl.model.planning.value_iteration`, reverse-mode
        differentiable in ``penalty`` for NUTS/HMC; forward mode is not supported).
    beta_prior : numpyro Distribution, optional
        A scalar continuous prior with positive support (e.g. ``LogNormal(0, 1)``): the
        rationality becomes the latent site ``beta`` and ``beta`` is ignored. With
        per-demonstrator ``demonstrations`` (pairs with a demonstrator column, or
        :class:`~bicrl.model.likelihood.PairCounts` of shape (D, S, A)) ``beta`` has shape
        (D,), one independent draw of this prior per demonstrator. Default None: ``beta``
        is fixed, and the model is exactly the one without this argument.
    features : Array, shape (S, K), 0/1, optional
        A state-feature matrix: ``constraints`` is then one bit per feature (shape (K,),
        plate ``feature``) and a state is constrained when any of its constrained features
        is present. A Bernoulli ``constraint_prior`` then has p scalar or of shape (K,).
        Default None: one bit per state, exactly the model without this argument.
    constraint_on : {"state", "state_action"}
        ``"state_action"``: ``constraints`` is one bit per (state, action), shape (S * A,)
        (bit ``s * A + a``, plate ``state_action``), and taking a constrained action pays
        the penalty instead of the state's reward (:mod:`bicrl.model.state_actions`). A
        Bernoulli ``constraint_prior`` then has p scalar or of shape (S * A,). Not with
        ``features``. Default ``"state"``: exactly the model without this argument.
    beta_scale_prior : numpyro Distribution, optional
        A hierarchical rationality: a scalar continuous prior with positive support of the
        latent site ``beta_scale``, shared by the demonstrators, and given it each
        demonstrator's ``beta / beta_scale`` is an independent draw of ``beta_prior``
        (:func:`~bicrl.model.priors.scaled_rationality_prior`; with ``LogNormal(0, s)``,
        ``log beta_d ~ Normal(log beta_scale, s)``). Needs ``beta_prior`` and
        per-demonstrator ``demonstrations``. Default None: independent betas, exactly the
        model without this argument.
    task_membership : Array, shape (S, T), 0/1, optional
        Per-task penalties for the disjoint union of ``T`` tasks (:mod:`~bicrl.model.tasks`):
        ``task_membership[s, t] = 1`` when state ``s`` belongs to task ``t``. ``penalty``
        then has shape (T,), inside ``plate("task", T)``, with the hierarchical prior
        ``penalty_location ~ penalty_prior``, ``penalty_spread ~ penalty_spread_prior``,
        ``penalty[t] ~ TruncatedNormal(penalty_location, penalty_spread, high=0)``. With
        ``warm_start`` the tasks' log likelihoods (T,) are recorded as the deterministic site
        ``task_log_likelihood``. One demonstrator (a scalar ``beta``) only. Default None:
        one penalty, exactly the model without this argument.
    penalty_spread_prior : numpyro Distribution, optional
        With ``task_membership``: the prior of ``penalty_spread``, scalar, continuous,
        positive support. Default ``HalfNormal(10)``
        (:data:`~bicrl.model.priors.DEFAULT_PENALTY_SPREAD_PRIOR`).

    Raises
    ------
    ValueError
        If a prior is of the wrong kind or the penalty prior allows ``r_p > 0``; if
        ``constraint_on`` is unknown or ``"state_action"`` comes with ``features``; or if a
        ``beta_scale_prior`` comes without ``beta_prior`` or per-demonstrator data.
    """
    constraint_on = validate_constraint_on(constraint_on, features)
    constraints, penalty = _latent_sites(
        mdp, penalty_prior, constraint_prior, features, constraint_on, task_membership, penalty_spread_prior
    )
    if beta_prior is not None or beta_scale_prior is not None:
        beta = _rationality_site(beta_prior, n_demonstrators_of(demonstrations), beta_scale_prior)
    if features is not None:
        constraints = state_constraints(features, constraints)
    if constraint_on == "state_action":
        constraints = constraints.reshape(mdp.n_states, mdp.n_actions)
    if task_membership is None:
        log_likelihood, solution = constraint_log_likelihood(
            mdp, demonstrations, constraints, penalty, beta, warm_start, tolerance, max_iterations
        )
    else:
        # Each state gets its task's penalty; the factor is the sum of the tasks' log likelihoods,
        # so that it equals the sum the kernel keeps when it accepts some tasks' moves and not others.
        state_penalty = penalty[jnp.argmax(task_membership, axis=-1)]
        _, solution = constraint_log_likelihood(
            mdp, demonstrations, constraints, state_penalty, beta, warm_start, tolerance, max_iterations
        )
        task_log_likelihood = boltzmann_task_log_likelihoods(solution.q_values, demonstrations, beta, task_membership)
        task_log_likelihood = jnp.where(solution.converged, task_log_likelihood, jnp.nan)
        log_likelihood = jnp.sum(task_log_likelihood)
        if warm_start is not None:
            numpyro.deterministic(TASK_LOG_LIKELIHOOD_SITE, task_log_likelihood)
    numpyro.factor(LOG_LIKELIHOOD_SITE, log_likelihood)
    if warm_start is not None:
        numpyro.deterministic(VALUE_FUNCTION_SITE, solution.values)


def bicrl_prior(
    mdp: TabularMDP,
    demonstrations: Demonstrations | None = None,
    beta=1.0,
    penalty_prior: dist.Distribution | None = None,
    constraint_prior: dist.Distribution | None = None,
    beta_prior: dist.Distribution | None = None,
    features=None,
    constraint_on: str = "state",
    beta_scale_prior: dist.Distribution | None = None,
    task_membership=None,
    penalty_spread_prior: dist.Distribution | None = None,
    **solver_options,
):
    """The priors of :func:`bicrl_model` alone: the same latent sites, no likelihood.

    It takes :func:`bicrl_model`'s arguments (and ignores all but the MDP and the priors),
    so that ``Predictive(bicrl_prior, num_samples=n)(key, *model_args, **model_kwargs)``
    draws from the prior of a run without solving an MDP per draw.
    """
    _latent_sites(
        mdp,
        penalty_prior,
        constraint_prior,
        features,
        validate_constraint_on(constraint_on, features),
        task_membership,
        penalty_spread_prior,
    )
    if beta_prior is not None or beta_scale_prior is not None:
        n_demonstrators = None if demonstrations is None else n_demonstrators_of(demonstrations)
        _rationality_site(beta_prior, n_demonstrators, beta_scale_prior)


def _rationality_site(beta_prior, n_demonstrators=None, beta_scale_prior=None):
    """Sample the latent rationality ``beta`` (after the other sites, so that their draws stay as they were).

    Shape () for one demonstrator; (D,) inside ``plate("demonstrator", D)`` for ``D``. With a
    ``beta_scale_prior``, ``beta_scale`` first and then ``beta`` given it (D betas only).
    """
    if beta_prior is None:
        raise ValueError("beta_scale_prior needs a beta_prior (the distribution of beta / beta_scale)")
    prior = validate_rationality_prior(beta_prior)
    if beta_scale_prior is not None:
        if n_demonstrators is None:
            raise ValueError(
                "beta_scale_prior needs one beta per demonstrator (demonstrations with a demonstrator column)"
            )
        scale = numpyro.sample(RATIONALITY_SCALE_SITE, validate_rationality_prior(beta_scale_prior, "beta_scale_prior"))
        prior = scaled_rationality_prior(prior, scale)
    if n_demonstrators is None:
        return numpyro.sample(RATIONALITY_SITE, prior)
    with numpyro.plate(DEMONSTRATOR_DIM, n_demonstrators):
        return numpyro.sample(RATIONALITY_SITE, prior)


def _latent_sites(
    mdp: TabularMDP,
    penalty_prior,
    constraint_prior,
    features=None,
    constraint_on: str = "state",
    task_membership=None,
    penalty_spread_prior=None,
):
    """Sample ``constraint_probability`` (Beta prior only), ``constraints`` and ``penalty``; return the last two.

    ``constraints`` has one bit per state, one per feature (plate ``feature``) with
    ``features``, or one per (state, action) (plate ``state_action``, flat) with
    ``constraint_on="state_action"``. With ``task_membership`` (S, T) ``penalty_location``
    and ``penalty_spread`` come after the bits, then ``penalty`` (T,) in ``plate("task")``.
    """
    penalty_prior = validate_penalty_prior(default_penalty_prior() if penalty_prior is None else penalty_prior)
    constraint_prior = validate_constraint_prior(
        default_constraint_prior() if constraint_prior is None else constraint_prior
    )
    if isinstance(constraint_prior, dist.Beta):
        # The same prior, compiled without NumPyro's boundary branch (bicrl.model.lean_beta).
        probability = numpyro.sample(CONSTRAINT_PROBABILITY_SITE, lean_beta(constraint_prior))
    else:
        probability = constraint_prior.probs
    if features is not None:
        plate_name, n_bits = FEATURE_DIM, features.shape[-1]
    elif constraint_on == "state_action":
        plate_name, n_bits = STATE_ACTION_DIM, n_constraint_bits(mdp.n_states, mdp.n_actions, constraint_on)
    else:
        plate_name, n_bits = "state", mdp.n_states
    with numpyro.plate(plate_name, n_bits):
        constraints = numpyro.sample(CONSTRAINTS_SITE, dist.Bernoulli(probs=probability))
    if task_membership is None:
        return constraints, numpyro.sample(PENALTY_SITE, penalty_prior)
    spread_prior = validate_spread_prior(
        default_penalty_spread_prior() if penalty_spread_prior is None else penalty_spread_prior
    )
    location = numpyro.sample(PENALTY_LOCATION_SITE, penalty_prior)
    spread = numpyro.sample(PENALTY_SPREAD_SITE, spread_prior)
    with numpyro.plate(TASK_DIM, task_membership.shape[-1]):
        penalty = numpyro.sample(PENALTY_SITE, task_penalty_prior(location, spread))
    return constraints, penalty
