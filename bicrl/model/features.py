"""Feature constraints: one bit per feature instead of one per state.

With a state-feature matrix ``features[s, k]`` (0/1) the latent ``constraints`` is a
K-vector over features, and a state is constrained when any of its constrained features is
present there:

    state_constrained[s] = any_k(features[s, k] & constraints[k]).

The same posterior over features then transfers to any layout with the same features
(:func:`posterior_predictive_constraints`).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "FEATURE_DIM",
    "posterior_predictive_constraints",
    "state_constraints",
    "validate_feature_names",
    "validate_features",
]

# The plate of feature bits: ArviZ names the dim of ``constraints`` after it.
FEATURE_DIM = "feature"


def state_constraints(features, constraints):
    """The state bits implied by feature bits.

    Parameters
    ----------
    features : Array, shape (S, K), 0/1
    constraints : Array, shape (..., K), 0/1

    Returns
    -------
    Array, shape (..., S), int32
        1 where the state has at least one constrained feature.
    """
    import jax.numpy as jnp  # here, not at the top: the file readers use this module's checks without JAX

    # A count of constrained features present, > 0 for "any": exact in any dtype.
    present = jnp.einsum("sk,...k->...s", jnp.asarray(features, jnp.int32), jnp.asarray(constraints, jnp.int32))
    return (present > 0).astype(jnp.int32)


def validate_features(features, n_states: int, name: str = "features") -> np.ndarray:
    """``features`` as an int32 array of shape (S, K), K >= 1, entries 0 or 1.

    Raises
    ------
    ValueError
        Naming ``name``: not a 2-D numeric array with one row per state and at least one
        column, or an entry other than 0 and 1.
    """
    try:
        array = np.asarray(features, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):  # ragged lists, strings, integers beyond float64
        raise ValueError(f"{name} must be a numeric {n_states} x K matrix of 0/1, got {features!r:.80}") from None
    if array.ndim != 2 or array.shape[0] != n_states or array.shape[1] < 1:
        raise ValueError(f"{name} must have shape ({n_states}, K) with K >= 1 (one row per state), got {array.shape}")
    if not np.all((array == 0) | (array == 1)):
        bad = array[~((array == 0) | (array == 1))][0]
        raise ValueError(f"{name} entries must be 0 or 1, got {bad:g}")
    return array.astype(np.int32)


def validate_feature_names(names, n_features: int, name: str = "feature_names") -> tuple[str, ...]:
    """``names`` as a tuple of ``n_features`` unique non-empty strings.

    Raises
    ------
    ValueError
        Naming ``name``, otherwise.
    """
    if isinstance(names, str) or not isinstance(names, (list, tuple)):
        raise ValueError(f"{name} must be a list of {n_features} unique strings, got {names!r:.80}")
    if len(names) != n_features or not all(isinstance(each, str) and each for each in names):
        raise ValueError(f"{name} must be {n_features} non-empty strings (one per feature), got {list(names)!r:.80}")
    if len(set(names)) != len(names):
        raise ValueError(f"{name} must be unique, got {list(names)!r:.80}")
    return tuple(names)


def posterior_predictive_constraints(features, constraint_draws) -> np.ndarray:
    """Per state of a layout, the posterior probability that it is constrained.

    Parameters
    ----------
    features : array, shape (S, K), 0/1
        The new layout's features (the posterior's, in the posterior's order).
    constraint_draws : array, shape (N, K), 0/1
        Posterior draws of the feature bits (chains and draws flattened).

    Returns
    -------
    ndarray, shape (S,)
        The mean over draws of ``any(features[s] & constraints_draw)``.
    """
    features = np.asarray(features, np.int64)
    draws = np.asarray(constraint_draws, np.int64)
    return np.mean((draws @ features.T) > 0, axis=0)
