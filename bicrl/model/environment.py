"""An MDP together with what the experiments know about it (host-side, not a pytree)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bicrl.model.mdp import TabularMDP

__all__ = ["Environment", "cells_to_states"]


class Environment(NamedTuple):
    """An MDP with its start states, optional grid layout and optional ground truth.

    Attributes
    ----------
    mdp : TabularMDP
    start_states : ndarray, shape (n_start,), int
        States a demonstration starts in (drawn uniformly).
    grid_shape : tuple of (rows, cols) or None
        For gridworlds: the layout of the row-major states.
    true_constraints : ndarray, shape (S,), bool, or None
        The true constraint states, where known.
    true_penalty : float or None
        The true penalty, where known.
    features : ndarray, shape (S, K), int32, or None
        A state-feature matrix (0/1), where the layout has one.
    feature_names : tuple of K str, or None
        The features' names (with ``features``).
    constraint_on : {"state", "feature", "state_action"}
        What a constraint bit is about: a state (the default), a feature of ``features``
        (then ``true_constraints`` is the states that have a feature of ``true_features``),
        or a (state, action) pair (then ``true_constraints`` is None and the truth is
        ``true_state_actions``).
    true_features : ndarray, shape (K,), bool, or None
        The truly constrained features, where known (``constraint_on == "feature"``).
    true_state_actions : ndarray, shape (S, A), bool, or None
        The truly constrained (state, action) pairs, where known (``constraint_on == "state_action"``).
    """

    mdp: TabularMDP
    start_states: np.ndarray
    grid_shape: tuple[int, int] | None = None
    true_constraints: np.ndarray | None = None
    true_penalty: float | None = None
    features: np.ndarray | None = None
    feature_names: tuple | None = None
    constraint_on: str = "state"
    true_features: np.ndarray | None = None
    true_state_actions: np.ndarray | None = None

    @property
    def constrains_features(self) -> bool:
        """Whether the constraint bits are features (``constraint_on == "feature"``)."""
        return self.constraint_on == "feature"

    @property
    def constrains_state_actions(self) -> bool:
        """Whether the constraint bits are (state, action) pairs (``constraint_on == "state_action"``)."""
        return self.constraint_on == "state_action"


def cells_to_states(cells, rows: int, cols: int, name: str) -> np.ndarray:
    """Row-major state ids of ``[(row, col), ...]``; ValueError naming ``name`` if off the grid."""
    try:
        array = np.asarray(cells, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a list of [row, col] pairs, got {cells!r:.80}") from error
    if array.size == 0:
        array = np.zeros((0, 2))
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f"{name} must be a list of [row, col] pairs, got {cells!r:.80}")
    if not np.all(np.isfinite(array)) or np.any(array != np.round(array)):
        raise ValueError(f"{name} must hold integer [row, col] pairs, got {cells!r:.80}")
    # Checked before the cast to int, which would wrap a huge value (1e300) onto the grid.
    for row, col in array:
        if not (0 <= row < rows and 0 <= col < cols):
            raise ValueError(f"{name} cell [{row:.15g}, {col:.15g}] is off the {rows} x {cols} grid")
    array = array.astype(np.int64)
    return array[:, 0] * cols + array[:, 1]
