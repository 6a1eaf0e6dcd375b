"""One BICRL problem: the MDP, the demonstrations, the rationality and the priors, validated once.

:func:`make_problem` validates its inputs on the host and returns a :class:`Problem`;
whatever receives a :class:`Problem` (the samplers' run functions, the kernel comparison,
active learning) trusts it and validates nothing again. Building a :class:`Problem`
directly, or with ``_replace``, skips the checks: the caller then vouches for its fields.

>>> from bicrl.model import gridworld, make_demonstrations
>>> env = gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)])
>>> demos = make_demonstrations([3, 2, 1], [0, 0, 2], n_states=4, n_actions=env.mdp.n_actions)
>>> problem = make_problem(env.mdp, demos, beta=2.0)
>>> problem.model_kwargs()
{'beta': 2.0}
>>> mdp, counts = problem.model_args()
>>> counts.counts.shape
(4, 4)
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist

from bicrl.model.demonstrations import Demonstrations, validate_demonstrations
from bicrl.model.features import validate_feature_names, validate_features
from bicrl.model.likelihood import PairCounts, pair_counts, validate_beta
from bicrl.model.mdp import TabularMDP
from bicrl.model.priors import validate_constraint_prior, validate_penalty_prior, validate_rationality_prior
from bicrl.model.state_actions import n_constraint_bits, validate_constraint_on

__all__ = ["Problem", "make_problem", "model_keyword_arguments"]


class Problem(NamedTuple):
    """What the posterior is conditioned on: the arguments of :func:`~bicrl.model.bicrl_model`.

    Built by :func:`make_problem`, which validates every field; a NamedTuple of arrays
    and distributions, hence a pytree.

    Attributes
    ----------
    mdp : TabularMDP
        The nominal MDP (its ``rewards`` are the nominal rewards ``R``).
    demonstrations : Demonstrations
        State-action pairs, fields of shape (N,), valid ids of ``mdp``.
    beta : float
        Boltzmann rationality of the demonstrator, finite and >= 0.
    penalty_prior : numpyro Distribution or None
        Prior of ``penalty`` (support <= 0); None for the model's default.
    constraint_prior : numpyro Distribution or None
        ``Bernoulli(p)`` or ``Beta(a, b)``; None for the model's default.
    beta_prior : numpyro Distribution or None
        Prior of a latent rationality (positive support); None (the default) for the
        fixed ``beta``.
    features : ndarray, shape (S, K), int32, or None
        A state-feature matrix (0/1): ``constraints`` is then one bit per feature
        (:func:`~bicrl.model.bicrl_model`); None (the default) for one bit per state.
    feature_names : tuple of K str, or None
        The features' names (the coordinate of ``constraints``' ``feature`` dim); with
        ``features`` only, by default ``"0" .. "K-1"``.
    beta_scale_prior : numpyro Distribution or None
        Prior of the demonstrators' shared rationality scale ``beta_scale`` (a hierarchical
        rationality, :func:`~bicrl.model.bicrl_model`); None (the default) for independent betas.
    task_membership : ndarray, shape (S, T), int32, or None
        Per-task penalties (several tasks, :func:`~bicrl.model.tasks.make_multitask_problem`):
        state ``s`` belongs to task ``t`` where it is 1; ``penalty`` is then one per task under
        a hierarchical prior (:func:`~bicrl.model.bicrl_model`). None (the default): one penalty.
    task_names : tuple of T str, or None
        With ``task_membership``: the coordinate of ``penalty``'s ``task`` dim.
    penalty_spread_prior : numpyro Distribution or None
        With ``task_membership``: the prior of ``penalty_spread``; None for the model's default.
    """

    mdp: TabularMDP
    demonstrations: Demonstrations
    beta: float
    penalty_prior: dist.Distribution | None
    constraint_prior: dist.Distribution | None
    beta_prior: dist.Distribution | None = None
    features: np.ndarray | None = None
    feature_names: tuple | None = None
    constraint_on: str = "state"
    beta_scale_prior: dist.Distribution | None = None
    task_membership: np.ndarray | None = None
    task_names: tuple | None = None
    penalty_spread_prior: dist.Distribution | None = None

    def model_kwargs(self) -> dict:
        """Keyword arguments of :func:`~bicrl.model.bicrl_model`: ``beta`` and the priors given.

        A prior left ``None`` is left out, so that the model's own default applies (it is
        stated once, in :func:`~bicrl.model.bicrl_model`).
        """
        model_kwargs = _model_kwargs(self.beta, self.penalty_prior, self.constraint_prior, self.beta_prior)
        if self.features is not None:
            # int32: the model counts the constrained features present, exact in integers.
            model_kwargs["features"] = jnp.asarray(self.features, jnp.int32)
        if self.constraint_on != "state":
            # Left out for state bits, so that their model's arguments stay as they were.
            model_kwargs["constraint_on"] = self.constraint_on
        if self.beta_scale_prior is not None:
            model_kwargs["beta_scale_prior"] = self.beta_scale_prior
        if self.task_membership is not None:
            model_kwargs["task_membership"] = jnp.asarray(self.task_membership, jnp.int32)
            if self.penalty_spread_prior is not None:
                model_kwargs["penalty_spread_prior"] = self.penalty_spread_prior
        return model_kwargs

    def model_args(self) -> tuple[TabularMDP, PairCounts]:
        """Positional arguments of :func:`~bicrl.model.bicrl_model`: the MDP and the pair counts.

        The counts ``(S, A)``, in the MDP's float dtype, are all the likelihood uses, and
        their shape is the MDP's: one compiled program (and one persistent-cache entry)
        serves every data set on this MDP. With a ``beta_prior`` and demonstrations with a
        demonstrator column they are ``(D, S, A)``, each demonstrator's apart (one latent
        ``beta`` each); with a fixed ``beta`` the column changes nothing (one shared beta).
        """
        mdp = self.mdp
        by_demonstrator = self.beta_prior is not None and self.demonstrations.demonstrator_names is not None
        return mdp, pair_counts(
            self.demonstrations, mdp.n_states, mdp.n_actions, mdp.rewards.dtype, by_demonstrator=by_demonstrator
        )

    @property
    def demonstrator_names(self):
        """The names of the demonstrators with a ``beta`` each (a ``beta_prior`` and a
        demonstrator column), else None: the coordinate of ``beta``'s ``demonstrator`` dim."""
        if self.beta_prior is None:
            return None
        return self.demonstrations.demonstrator_names


def make_problem(
    mdp: TabularMDP,
    demonstrations: Demonstrations,
    *,
    beta: float = 1.0,
    penalty_prior: dist.Distribution | None = None,
    constraint_prior: dist.Distribution | None = None,
    beta_prior: dist.Distribution | None = None,
    features=None,
    feature_names=None,
    constraint_on: str = "state",
    beta_scale_prior: dist.Distribution | None = None,
) -> Problem:
    """Validate a BICRL problem on the host, once; the :class:`Problem` that every run then trusts.

    Parameters
    ----------
    mdp : TabularMDP
    demonstrations : Demonstrations
        State-action pairs, fields of shape (N,), N >= 1.
    beta : float
        Boltzmann rationality, finite and >= 0 (in JAX's float dtype).
    penalty_prior : numpyro Distribution, optional
        Scalar, continuous, support <= 0. Default: the model's (see :func:`~bicrl.model.bicrl_model`).
    constraint_prior : numpyro Distribution, optional
        ``Bernoulli(p)`` or ``Beta(a, b)``. Default: the model's.
    beta_prior : numpyro Distribution, optional
        Scalar, continuous, positive support (e.g. ``LogNormal(0, 1)``): the rationality
        becomes the latent site ``beta`` and ``beta`` is ignored. Default None (fixed ``beta``).
        With demonstrations that have a demonstrator column, one ``beta`` per demonstrator
        (shape (D,), independent draws of this prior); with a fixed ``beta`` they all share it.
    features : array, shape (S, K), 0/1, optional
        A state-feature matrix (rows in state order): ``constraints`` becomes one bit per
        feature, a state constrained when any of its constrained features is present.
        Default None (one bit per state, the problem exactly as without it).
    feature_names : sequence of K unique str, optional
        With ``features`` only; default ``"0" .. "K-1"``.
    constraint_on : {"state", "state_action"}
        ``"state_action"``: one constraint bit per (state, action), ``S * A`` of them,
        state-major (bit ``s * A + a``); a constrained action's reward is the penalty.
        Not with ``features``. Default ``"state"``.
    beta_scale_prior : numpyro Distribution, optional
        Scalar, continuous, positive support: a hierarchical rationality, the demonstrators'
        shared scale ``beta_scale`` with each ``beta_d / beta_scale ~ beta_prior``. Needs a
        ``beta_prior`` and demonstrations with a demonstrator column naming two or more
        demonstrators (with one, the scale and that demonstrator's own deviation from it
        cannot be told apart: give ``beta_prior`` alone). Default None.

    Returns
    -------
    Problem
        With the demonstrations re-validated (int32 arrays) and ``beta`` a float.

    Raises
    ------
    ValueError
        Naming the argument: an ``mdp`` that is not a :class:`TabularMDP`, demonstrations
        that do not fit it (:func:`~bicrl.model.validate_demonstrations`), a bad ``beta``
        (:func:`~bicrl.model.likelihood.validate_beta`) or prior
        (:func:`~bicrl.model.validate_penalty_prior`, :func:`~bicrl.model.validate_constraint_prior`,
        :func:`~bicrl.model.priors.validate_rationality_prior`); ``features`` that are not an
        (S, K) matrix of 0/1, ``feature_names`` that are not K unique strings (or come without
        ``features``), a Bernoulli ``constraint_prior`` with features whose p is neither scalar
        nor of shape (K,); ``constraint_on`` unknown or ``"state_action"`` with ``features``,
        a Bernoulli ``constraint_prior`` with state-action bits whose p is neither scalar nor
        of shape (S * A,); a ``beta_scale_prior`` without a ``beta_prior`` or without two or
        more demonstrators.
    """
    if not isinstance(mdp, TabularMDP):
        raise ValueError(f"mdp must be a TabularMDP, got {type(mdp).__name__}")
    demonstrations = validate_demonstrations(demonstrations, mdp)
    arguments = _validated_model_arguments(beta, penalty_prior, constraint_prior, beta_prior)
    constraint_on = validate_constraint_on(constraint_on, features)
    if constraint_on == "state_action":
        n_bits = n_constraint_bits(mdp.n_states, mdp.n_actions, constraint_on)
        prior = arguments[2]
        if isinstance(prior, dist.BernoulliProbs) and np.shape(prior.probs) not in ((), (n_bits,)):
            raise ValueError(
                f"constraint_prior: with state-action constraints, a Bernoulli probability must be scalar or one "
                f"per (state, action) ({n_bits},), got shape {np.shape(prior.probs)}"
            )
    if beta_scale_prior is not None:
        beta_scale_prior = _validated_scale_prior(beta_scale_prior, beta_prior, demonstrations)
    if features is None:
        if feature_names is not None:
            raise ValueError("feature_names given without features")
        return Problem(mdp, demonstrations, *arguments, constraint_on=constraint_on, beta_scale_prior=beta_scale_prior)
    features = validate_features(features, mdp.n_states)
    n_features = features.shape[1]
    if feature_names is None:
        feature_names = tuple(str(k) for k in range(n_features))
    feature_names = validate_feature_names(feature_names, n_features)
    prior = arguments[2]
    if isinstance(prior, dist.BernoulliProbs) and np.shape(prior.probs) not in ((), (n_features,)):
        raise ValueError(
            f"constraint_prior: with features, a Bernoulli probability must be scalar or one per feature "
            f"({n_features},), got shape {np.shape(prior.probs)}"
        )
    return Problem(
        mdp,
        demonstrations,
        *arguments,
        features=features,
        feature_names=feature_names,
        beta_scale_prior=beta_scale_prior,
    )


def model_keyword_arguments(beta: float = 1.0, penalty_prior=None, constraint_prior=None, beta_prior=None) -> dict:
    """Validated keyword arguments of :func:`~bicrl.model.bicrl_model` without demonstrations.

    For a sampler built once for many data sets on one model
    (:func:`~bicrl.samplers.batch.grid_walk_batch_sampler`); one problem is a :class:`Problem`
    (:meth:`Problem.model_kwargs`).

    Raises
    ------
    ValueError
        Naming the argument, as :func:`make_problem`.
    """
    return _model_kwargs(*_validated_model_arguments(beta, penalty_prior, constraint_prior, beta_prior))


def _validated_model_arguments(beta, penalty_prior, constraint_prior, beta_prior=None) -> tuple:
    return (
        validate_beta(beta),
        None if penalty_prior is None else validate_penalty_prior(penalty_prior),
        None if constraint_prior is None else validate_constraint_prior(constraint_prior),
        None if beta_prior is None else validate_rationality_prior(beta_prior),
    )


def _validated_scale_prior(beta_scale_prior, beta_prior, demonstrations):
    """``beta_scale_prior`` checked against the rest of the problem (see :func:`make_problem`)."""
    if beta_prior is None:
        raise ValueError("beta_scale_prior needs a beta_prior (the distribution of each beta / beta_scale)")
    names = demonstrations.demonstrator_names
    if names is None or len(names) < 2:
        found = "no demonstrator column" if names is None else f"only demonstrator {names[0]!r}"
        raise ValueError(f"beta_scale_prior needs two or more demonstrators (a demonstrator column), got {found}")
    return validate_rationality_prior(beta_scale_prior, "beta_scale_prior")


def _model_kwargs(beta: float, penalty_prior, constraint_prior, beta_prior=None) -> dict:
    # A prior left None stays out, so that the model's own default applies (and, for the
    # rationality, the model without a latent beta is exactly the one it was).
    model_kwargs = {"beta": beta}
    if penalty_prior is not None:
        model_kwargs["penalty_prior"] = penalty_prior
    if constraint_prior is not None:
        model_kwargs["constraint_prior"] = constraint_prior
    if beta_prior is not None:
        model_kwargs["beta_prior"] = beta_prior
    return model_kwargs
