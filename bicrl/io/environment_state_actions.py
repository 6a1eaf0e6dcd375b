"""ENV.json's ``true_constraints`` with ``"constraint_on": "state_action"``: constrained (state, action) pairs.

With state-action constraints a constraint bit is a pair (state, action), and
``true_constraints`` lists the truly constrained pairs:

- ``gridworld``: ``[row, col, action]`` triples, the action named ``"up"``, ``"down"``,
  ``"left"`` or ``"right"`` (:data:`~bicrl.model.gridworld.ACTION_NAMES`), e.g.
  ``[[2, 2, "up"], [1, 2, "left"]]``;
- ``tabular``: ``[state, action]`` pairs of integer ids.

Every check raises :class:`~bicrl.io.values.SpecError` naming ``true_constraints``.
"""

from __future__ import annotations

import numpy as np

from bicrl.io.values import SpecError, is_int

__all__ = ["GRID_ACTION_NAMES", "spec_true_grid_actions", "spec_true_state_actions"]

# The gridworld's actions in their id order (bicrl.model.gridworld.ACTION_NAMES, which imports
# JAX with bicrl.model; tests/io/test_environment_state_actions.py checks the two agree).
GRID_ACTION_NAMES = ("up", "down", "left", "right")


def spec_true_grid_actions(spec: dict, rows: int, cols: int) -> np.ndarray:
    """A gridworld's ``true_constraints`` as ``[row, col, action name]`` triples: a bool (S, A) table.

    Raises
    ------
    SpecError
        Naming ``true_constraints``: not a list of such triples, a cell off the grid, an
        unknown action name.
    """
    value = spec["true_constraints"]
    truth = np.zeros((rows * cols, len(GRID_ACTION_NAMES)), bool)
    if not isinstance(value, list):
        raise SpecError("true_constraints", f'must be a list of [row, col, "action"] triples, got {value!r:.80}')
    for entry in value:
        if not (isinstance(entry, list) and len(entry) == 3 and is_int(entry[0]) and is_int(entry[1])):
            raise SpecError(
                "true_constraints",
                f'with constraint_on state_action, must list [row, col, "action"] triples, got element {entry!r:.80}',
            )
        row, col, action = entry
        if not (0 <= row < rows and 0 <= col < cols):
            raise SpecError("true_constraints", f"cell [{row}, {col}] is off the {rows} x {cols} grid")
        if not isinstance(action, str) or action not in GRID_ACTION_NAMES:
            raise SpecError(
                "true_constraints", f"unknown action {action!r:.40} (actions: {', '.join(GRID_ACTION_NAMES)})"
            )
        truth[row * cols + col, GRID_ACTION_NAMES.index(action)] = True
    return truth


def spec_true_state_actions(spec: dict, n_states: int, n_actions: int) -> np.ndarray:
    """A tabular ``true_constraints`` as ``[state, action]`` id pairs: a bool (S, A) table.

    Raises
    ------
    SpecError
        Naming ``true_constraints``: not a list of integer pairs, an id out of range.
    """
    value = spec["true_constraints"]
    truth = np.zeros((n_states, n_actions), bool)
    if not isinstance(value, list):
        raise SpecError("true_constraints", f"must be a list of [state, action] pairs, got {value!r:.80}")
    for entry in value:
        if not (isinstance(entry, list) and len(entry) == 2 and all(is_int(x) for x in entry)):
            raise SpecError(
                "true_constraints",
                f"with constraint_on state_action, must list [state, action] integer pairs, got element {entry!r:.80}",
            )
        state, action = entry
        if not 0 <= state < n_states:
            raise SpecError("true_constraints", f"state id {state} out of range [0, {n_states})")
        if not 0 <= action < n_actions:
            raise SpecError("true_constraints", f"action id {action} out of range [0, {n_actions})")
        truth[state, action] = True
    return truth
