"""ENV.json's optional feature keys: ``features``, ``feature_names`` and ``constraint_on``.

Shared by the ``gridworld`` and ``tabular`` types:

- ``"features"``: an S x K matrix of 0/1, one row per state (row-major on a grid);
- ``"feature_names"``: K unique non-empty strings (default ``"0" .. "K-1"``);
- ``"constraint_on"``: ``"state"`` (the default: one constraint bit per state),
  ``"feature"`` (one per feature; needs ``"features"``) or ``"state_action"`` (one per
  (state, action) pair; not with ``"features"``, see
  :mod:`bicrl.io.environment_state_actions`). With ``"feature"``, ``"true_constraints"``
  lists feature names, and a state is truly constrained when any of those features is present.

Every check raises :class:`~bicrl.io.values.SpecError` naming the key.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bicrl.io.values import SpecError, has_non_number

__all__ = ["CONSTRAINT_TARGETS", "FEATURE_KEYS", "FeatureSpec", "spec_features"]

FEATURE_KEYS = ("features", "feature_names", "constraint_on")
CONSTRAINT_TARGETS = ("state", "feature", "state_action")


class FeatureSpec(NamedTuple):
    """The feature keys of one ENV.json, validated.

    Attributes
    ----------
    features : ndarray, shape (S, K), int32, or None
    feature_names : tuple of K str, or None
    constraint_on : {"state", "feature", "state_action"}
    true_features : ndarray, shape (K,), bool, or None
        With ``constraint_on == "feature"`` and ``true_constraints``: the features named there.
    """

    features: np.ndarray | None
    feature_names: tuple | None
    constraint_on: str
    true_features: np.ndarray | None

    @property
    def true_features_named(self) -> bool:
        """Whether ``true_constraints`` named features (so it holds no states or cells)."""
        return self.constraint_on == "feature"


def spec_features(spec: dict, n_states: int) -> FeatureSpec:
    """Validate the feature keys of ``spec`` (and ``true_constraints`` when it names features).

    Raises
    ------
    SpecError
        Naming the key: ``features`` not an S x K matrix of 0/1, ``feature_names`` not K
        unique strings (or given without ``features``), ``constraint_on`` unknown,
        ``"feature"`` without ``features`` or ``"state_action"`` with them,
        ``true_constraints`` not a list of known feature names.
    """
    constraint_on = spec.get("constraint_on", "state")
    if not isinstance(constraint_on, str) or constraint_on not in CONSTRAINT_TARGETS:
        raise SpecError("constraint_on", f"must be one of {', '.join(CONSTRAINT_TARGETS)}, got {constraint_on!r:.80}")
    if constraint_on == "state_action" and "features" in spec:
        raise SpecError("constraint_on", '"state_action" with a "features" matrix is not implemented')
    if "features" not in spec:
        if "feature_names" in spec:
            raise SpecError("feature_names", "given without features")
        if constraint_on == "feature":
            raise SpecError("constraint_on", '"feature" needs a "features" matrix')
        return FeatureSpec(None, None, constraint_on, None)
    # Here, not at the top: importing bicrl.model imports NumPyro, and an ENV.json without
    # features is checked without it.
    from bicrl.model.features import validate_feature_names, validate_features

    value = spec["features"]
    # Booleans are not numbers here (as everywhere in ENV.json): 0 and 1 only.
    if not isinstance(value, list) or has_non_number(value, depth=2):
        raise SpecError("features", f"must be a nested list of 0/1 of shape ({n_states}, K), got {value!r:.80}")
    try:
        features = validate_features(value, n_states, name="matrix")
    except ValueError as error:
        raise SpecError("features", str(error)) from error
    n_features = features.shape[1]
    names = spec.get("feature_names", [str(k) for k in range(n_features)])
    try:
        names = validate_feature_names(names, n_features, name="names")
    except ValueError as error:
        raise SpecError("feature_names", str(error)) from error
    true_features = None
    if constraint_on == "feature" and "true_constraints" in spec:
        listed = spec["true_constraints"]
        if not isinstance(listed, list) or not all(isinstance(name, str) for name in listed):
            raise SpecError(
                "true_constraints", f"with constraint_on feature, must list feature names, got {listed!r:.80}"
            )
        unknown = [name for name in listed if name not in names]
        if unknown:
            raise SpecError("true_constraints", f"unknown feature {unknown[0]!r:.80} (features: {', '.join(names)})")
        true_features = np.isin(np.asarray(names), listed)
    return FeatureSpec(features, names, constraint_on, true_features)
