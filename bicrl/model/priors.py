"""Priors of the BICRL model: validation and parsing of prior strings.

Prior strings name a NumPyro distribution with numeric arguments, e.g.
``"Uniform(-30, 0)"``, ``"TruncatedNormal(-10, 5, high=0)"``, ``"Bernoulli(0.2)"``,
``"Beta(1, 9)"``. They are parsed with :mod:`ast` (literal numbers only), never eval'd.
"""

from __future__ import annotations

import ast
import inspect

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist

__all__ = [
    "DEFAULT_CONSTRAINT_PRIOR",
    "DEFAULT_PENALTY_PRIOR",
    "PAPER_CONSTRAINT_PRIOR",
    "default_penalty_prior",
    "default_constraint_prior",
    "paper_constraint_prior",
    "parse_distribution",
    "validate_penalty_prior",
    "validate_constraint_prior",
    "validate_rationality_prior",
    "scaled_rationality_prior",
    "DEFAULT_PENALTY_SPREAD_PRIOR",
    "default_penalty_spread_prior",
    "task_penalty_prior",
    "validate_spread_prior",
]


# The defaults of the Python API and of the command line, stated once (the command line reads
# these strings from this file's source, so that --help imports no JAX).
DEFAULT_PENALTY_PRIOR = "Uniform(-30, 0)"
# Hierarchical: the share p of constrained states is learnt, with prior mean 0.1. Under the
# paper's Bernoulli(0.5) (or Beta(1, 1)) chains freeze in modes with dozens of bits on, and
# exact enumeration puts real mass on that ridge when data are few (see the README's
# "Defaults" section and benchmarks/README.md, "The ridge").
DEFAULT_CONSTRAINT_PRIOR = "Beta(1, 9)"
# The paper's prior (Section 4.1), for reproductions.
PAPER_CONSTRAINT_PRIOR = "Bernoulli(0.5)"
# Per-task penalties (several tasks): the prior of the spread of the tasks' penalties around
# their shared location. Its scale is a third of the default penalty prior's width, so that
# tasks whose penalties differ by a good part of that range are plausible a priori.
DEFAULT_PENALTY_SPREAD_PRIOR = "HalfNormal(10)"


def default_penalty_prior() -> dist.Distribution:
    """The default penalty prior, :data:`DEFAULT_PENALTY_PRIOR` (``Uniform(-30, 0)``)."""
    return parse_distribution(DEFAULT_PENALTY_PRIOR, "default penalty prior")


def default_penalty_spread_prior() -> dist.Distribution:
    """The default prior of the tasks' penalty spread, :data:`DEFAULT_PENALTY_SPREAD_PRIOR` (``HalfNormal(10)``)."""
    return parse_distribution(DEFAULT_PENALTY_SPREAD_PRIOR, "default penalty spread prior")


def task_penalty_prior(location, spread) -> dist.Distribution:
    """A task's penalty given the hierarchical location and spread: ``TruncatedNormal(location, spread, high=0)``.

    A normal around the shared location, cut at 0 so that every penalty stays ``<= 0``. It
    has a closed-form ``cdf`` and ``icdf`` (NumPyro's right-truncated normal), which the
    Gibbs kernel's griddy penalty draw needs (:mod:`~bicrl.samplers.penalty_grid`).

    Parameters
    ----------
    location : Array, shape ()
        ``<= 0`` (a draw of the penalty prior); it may be traced.
    spread : Array, shape ()
        ``> 0``; it may be traced.

    Returns
    -------
    numpyro Distribution
        Scalar, support ``(-inf, 0]``.
    """
    return dist.TruncatedNormal(location, spread, high=0.0)


def validate_spread_prior(prior, name: str = "penalty_spread_prior") -> dist.Distribution:
    """Check that ``prior`` is a scalar continuous distribution with positive support (the tasks' penalty spread).

    Raises
    ------
    ValueError
        Naming ``name``: not a NumPyro distribution, discrete, not scalar, a support not
        bounded below by 0, or a log density that is not finite at its own draw.
    """
    return _validate_positive_scalar_prior(prior, name, "spread")


def default_constraint_prior() -> dist.Distribution:
    """The default constraint prior, :data:`DEFAULT_CONSTRAINT_PRIOR`: a ``Beta(1, 9)`` share of constrained states.

    Each state is constrained with a shared probability ``p``, itself a latent site
    (``constraint_probability``) with this Beta prior.
    """
    return parse_distribution(DEFAULT_CONSTRAINT_PRIOR, "default constraint prior")


def paper_constraint_prior() -> dist.Distribution:
    """The paper's constraint prior, :data:`PAPER_CONSTRAINT_PRIOR`: ``Bernoulli(0.5)`` independently per state."""
    return parse_distribution(PAPER_CONSTRAINT_PRIOR, "paper constraint prior")


def _literal_number(node, text: str, name: str):
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        value = _literal_number(node.operand, text, name)
        return -value if isinstance(node.op, ast.USub) else value
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return float(node.value)
    raise ValueError(f"{name}: arguments of {text!r} must be numbers, got {ast.unparse(node)!r}")


def parse_distribution(text: str, name: str = "prior") -> dist.Distribution:
    """Parse ``"Name(arg, ..., key=value)"`` into a NumPyro distribution.

    Parameters
    ----------
    text : str
        A distribution of ``numpyro.distributions`` with numeric arguments.
    name : str
        What the prior is for, used in error messages (e.g. ``"--penalty-prior"``).

    Raises
    ------
    ValueError
        If the string is not a call, names no NumPyro distribution, has non-numeric
        or non-finite arguments, or the distribution rejects them.
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"{name}: expected a string such as 'Uniform(-30, 0)', got {text!r}")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as error:
        raise ValueError(f"{name}: cannot parse {text!r} as 'Name(arguments)'") from error
    call = tree.body
    if not isinstance(call, ast.Call) or not isinstance(call.func, ast.Name):
        raise ValueError(f"{name}: expected 'Name(arguments)', got {text!r}")
    # Some public names (Bernoulli, TruncatedNormal) are factory functions, not classes.
    factory = getattr(dist, call.func.id, None) if call.func.id in dist.__all__ else None
    if not callable(factory) or (inspect.isclass(factory) and not issubclass(factory, dist.Distribution)):
        raise ValueError(f"{name}: {call.func.id!r} is not a numpyro distribution")
    arguments = [_literal_number(node, text, name) for node in call.args]
    keywords = {keyword.arg: _literal_number(keyword.value, text, name) for keyword in call.keywords}
    if None in keywords:
        raise ValueError(f"{name}: '**' arguments are not allowed in {text!r}")
    if len(keywords) != len(call.keywords):
        repeated = next(k.arg for i, k in enumerate(call.keywords) if k.arg in {j.arg for j in call.keywords[:i]})
        raise ValueError(f"{name}: keyword {repeated!r} given twice in {text!r}")
    if not all(np.isfinite(value) for value in [*arguments, *keywords.values()]):
        raise ValueError(f"{name}: arguments must be finite in {text!r}")
    # A number beyond the float dtype (1e39 in float32) becomes inf inside the distribution.
    float_dtype = jnp.zeros(()).dtype
    largest = float(np.finfo(float_dtype).max)
    too_large = [value for value in [*arguments, *keywords.values()] if abs(value) > largest]
    if too_large:
        raise ValueError(f"{name}: argument {too_large[0]:g} in {text!r} overflows {np.dtype(float_dtype).name}")
    try:
        distribution = factory(*arguments, **keywords, validate_args=True)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name}: invalid arguments in {text!r}: {error}") from error
    if not isinstance(distribution, dist.Distribution):
        raise ValueError(f"{name}: {call.func.id!r} is not a numpyro distribution")
    return distribution


def _check_continuous_scalar(prior, name: str) -> None:
    """Refuse anything but a continuous, scalar NumPyro distribution (the penalty's and beta's priors)."""
    if not isinstance(prior, dist.Distribution):
        raise ValueError(f"{name} must be a numpyro distribution, got {type(prior).__name__}")
    if prior.is_discrete:
        raise ValueError(f"{name} must be continuous, got {type(prior).__name__}")
    if prior.batch_shape != () or prior.event_shape != ():
        raise ValueError(
            f"{name} must be scalar, got batch shape {prior.batch_shape} and event shape {prior.event_shape}"
        )


def validate_penalty_prior(prior, name: str = "penalty_prior") -> dist.Distribution:
    """Check that ``prior`` is a scalar continuous distribution with support <= 0.

    Raises
    ------
    ValueError
        If the prior is not a NumPyro distribution, is discrete, is not scalar, or its
        support reaches above 0 (the penalty of a constraint state must be <= 0).
    """
    _check_continuous_scalar(prior, name)
    upper_bound = getattr(prior.support, "upper_bound", None)
    if upper_bound is None:
        raise ValueError(
            f"{name} must have support bounded above by 0 (penalty <= 0); "
            f"{type(prior).__name__} has support {prior.support}"
        )
    try:
        upper_value = float(np.asarray(upper_bound))
    except (TypeError, ValueError, Exception):  # a traced bound cannot be checked on the host
        return prior
    if upper_value > 0:
        raise ValueError(f"{name} allows a positive penalty: its support reaches {upper_value} > 0")
    lower_bound = getattr(prior.support, "lower_bound", None)
    if lower_bound is not None and not float(np.asarray(lower_bound)) < upper_value:
        raise ValueError(f"{name} has an empty support: lower bound {float(np.asarray(lower_bound))} >= {upper_value}")
    draw, log_density = _probe(prior)
    if log_density is not None and not np.isfinite(log_density):
        raise ValueError(
            f"{name} has log density {log_density} at its own draw {draw}: its parameters are too extreme for "
            f"{jnp.zeros(()).dtype} (an overflowing bound, a vanishing scale, or no mass left in its support)"
        )
    return prior


def _probe(prior):
    """One draw of ``prior`` (fixed key) and its log density, or ``(None, None)`` if traced."""
    try:
        draw = prior.sample(jax.random.key(0))
        return float(np.asarray(draw)), float(np.asarray(prior.log_prob(draw)))
    except Exception:  # a traced parameter (the model validates under jit too): nothing to check on the host
        return None, None


def validate_rationality_prior(prior, name: str = "beta_prior") -> dist.Distribution:
    """Check that ``prior`` is a scalar continuous distribution with positive support (for a latent ``beta``).

    Positive support means a lower bound >= 0 that NumPyro states (``positive``,
    ``interval(0.5, 5)``, ...): a ``Normal`` would give the rationality a negative value.

    Raises
    ------
    ValueError
        Naming ``name``: not a NumPyro distribution, discrete, not scalar, a support not
        bounded below by 0, or a log density that is not finite at its own draw.
    """
    return _validate_positive_scalar_prior(prior, name, "beta")


def _validate_positive_scalar_prior(prior, name: str, quantity: str) -> dist.Distribution:
    """The checks of the rationality and spread priors; ``quantity`` names the variable in the message."""
    _check_continuous_scalar(prior, name)
    lower_bound = getattr(prior.support, "lower_bound", None)
    lower_value = _concrete(lower_bound) if lower_bound is not None else None
    if lower_bound is None or (lower_value is not None and not float(lower_value) >= 0.0):
        raise ValueError(
            f"{name} must have positive support ({quantity} > 0); {type(prior).__name__} has support {prior.support}"
        )
    draw, log_density = _probe(prior)
    if log_density is not None and not np.isfinite(log_density):
        raise ValueError(f"{name} has log density {log_density} at its own draw {draw}: its parameters are too extreme")
    return prior


def scaled_rationality_prior(prior: dist.Distribution, scale) -> dist.Distribution:
    """The distribution of ``scale * u`` for ``u ~ prior``: a demonstrator's ``beta`` given the shared scale.

    With a hierarchical rationality (:func:`~bicrl.model.bicrl_model` with a
    ``beta_scale_prior``) each demonstrator's ``beta / beta_scale`` is a draw of ``prior``:
    the density is ``prior(beta / scale) / scale`` and the support is the prior's, scaled
    (``Uniform(0.1, 5)`` becomes ``Uniform(0.1 scale, 5 scale)``; a positive support stays
    positive), so that the samplers' support checks see it.

    Parameters
    ----------
    prior : numpyro Distribution
        A validated rationality prior (:func:`validate_rationality_prior`), scalar.
    scale : Array, shape ()
        The shared scale, > 0 (it may be traced).

    Returns
    -------
    numpyro Distribution
        Scalar, continuous, with positive support.
    """
    # The transform's domain must be the prior's support: by default it is the real line, and
    # the transformed distribution would then claim support on all of it.
    return dist.TransformedDistribution(prior, dist.transforms.AffineTransform(0.0, scale, domain=prior.support))


def validate_constraint_prior(prior, name: str = "constraint_prior") -> dist.Distribution:
    """Check that ``prior`` is ``Bernoulli(p)`` (scalar or per state) or ``Beta(a, b)`` on a shared p.

    Raises
    ------
    ValueError
        Otherwise, or when a probability lies outside [0, 1].
    """
    if isinstance(prior, dist.BernoulliProbs):
        probs = _concrete(prior.probs)
        if probs is not None and (not np.all(np.isfinite(probs)) or np.any((probs < 0) | (probs > 1))):
            raise ValueError(f"{name}: Bernoulli probability must lie in [0, 1], got {probs}")
        return prior
    if isinstance(prior, dist.Beta):
        if prior.batch_shape != ():
            raise ValueError(f"{name}: Beta prior on the shared probability must be scalar, got {prior.batch_shape}")
        return prior
    raise ValueError(f"{name} must be Bernoulli(p) or Beta(a, b), got {type(prior).__name__}")


def _concrete(value):
    try:
        return np.asarray(value, dtype=np.float64)
    except Exception:  # a tracer: nothing to check on the host
        return None
