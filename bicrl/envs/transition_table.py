"""Read and validate a Gymnasium-style transition table ``P`` (untrusted) into padded NumPy arrays.

Gymnasium's toy-text environments (FrozenLake, CliffWalking, Taxi) expose their dynamics as
``env.unwrapped.P``: ``P[s][a]`` is a list of outcomes ``(probability, next_state, reward,
terminated)``. This module needs no Gymnasium: it reads any object of that shape, so that a
table from elsewhere, or a hostile one, is checked the same way.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from bicrl.model.mdp import MAX_STATES, ROW_SUM_TOLERANCE

__all__ = ["TransitionTable", "read_transition_table", "transition_table_of_env"]

# Outcomes kept per (state, action): a table with more is refused (a real one has a handful;
# the padded arrays hold S * A * K entries, so a forged row of millions would exhaust memory).
MAX_OUTCOMES = 64


class TransitionTable(NamedTuple):
    """A transition table as padded arrays (host-side NumPy).

    Attributes
    ----------
    next_state : ndarray, shape (S, A, K), int64
        ``next_state[s, a, k]``: the k-th outcome's state; padding points at state 0.
    prob : ndarray, shape (S, A, K), float64
        Its probability (0 for padding); each ``(s, a)`` row sums to 1.
    reward : ndarray, shape (S, A, K), float64
        The reward of that transition (0 for padding).
    terminated : ndarray, shape (S, A, K), bool
        Whether that transition ends the episode (False for padding).
    """

    next_state: np.ndarray
    prob: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray

    @property
    def n_states(self) -> int:
        return self.next_state.shape[0]

    @property
    def n_actions(self) -> int:
        return self.next_state.shape[1]


def _entries(container, where: str) -> list:
    """The values of a dict keyed ``0..n-1`` or of a list, in key order; ValueError naming ``where`` otherwise."""
    if isinstance(container, Mapping):
        keys = list(container.keys())
        if any(isinstance(key, bool) or not isinstance(key, numbers.Integral) for key in keys):
            raise ValueError(f"{where}: keys must be the integers 0..{len(keys) - 1}, got {keys[:5]!r:.80}")
        if sorted(int(key) for key in keys) != list(range(len(keys))):
            raise ValueError(f"{where}: keys must be the integers 0..{len(keys) - 1}, got {sorted(keys)[:5]!r:.80}")
        return [container[key] for key in range(len(keys))]
    if isinstance(container, Sequence) and not isinstance(container, (str, bytes)):
        return list(container)
    raise ValueError(f"{where}: must be a dict or list, got {type(container).__name__}")


def _real(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{where}: must be a real number, got {value!r:.80}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{where}: must be finite, got {value!r:.80}")
    return number


def _outcome(outcome, where: str, n_states: int) -> tuple[float, int, float, bool]:
    if not isinstance(outcome, Sequence) or isinstance(outcome, (str, bytes)) or len(outcome) != 4:
        raise ValueError(f"{where}: must be a (probability, next_state, reward, terminated) tuple, got {outcome!r:.80}")
    probability, next_state, reward, terminated = outcome
    probability = _real(probability, f"{where} probability")
    if not 0.0 <= probability <= 1.0:
        raise ValueError(f"{where} probability: must lie in [0, 1], got {probability!r}")
    if isinstance(next_state, (bool, np.bool_)) or not isinstance(next_state, numbers.Integral):
        raise ValueError(f"{where} next_state: must be an integer state id, got {next_state!r:.80}")
    if not 0 <= int(next_state) < n_states:
        raise ValueError(f"{where} next_state: state id {int(next_state)} out of range [0, {n_states})")
    reward = _real(reward, f"{where} reward")
    if not isinstance(terminated, (bool, np.bool_)):
        raise ValueError(f"{where} terminated: must be a bool, got {terminated!r:.80}")
    return probability, int(next_state), reward, bool(terminated)


def read_transition_table(table, name: str = "P") -> TransitionTable:
    """Validate a table ``P[s][a] = [(probability, next_state, reward, terminated), ...]`` and pad it.

    Parameters
    ----------
    table : dict or list
        Indexed by the states ``0..S-1``, each entry indexed by the actions ``0..A-1`` (the
        same ``A`` for every state), each holding 1 to :data:`MAX_OUTCOMES` outcomes.
    name : str
        What to call the table in messages (``"env.unwrapped.P"``).

    Returns
    -------
    TransitionTable
        ``K`` = the largest number of outcomes of any ``(s, a)``.

    Raises
    ------
    ValueError
        ``"<name>[s][a][k] <field>: <what is wrong>"``: a table that is not indexed by
        ``0..S-1`` / ``0..A-1``, a state count of 0 or above ``MAX_STATES``, outcomes that are
        not 4-tuples, probabilities outside [0, 1] or a row not summing to 1, a next state
        out of range, a non-finite reward, or a ``terminated`` that is not a bool.
    """
    states = _entries(table, name)
    n_states = len(states)
    if not 1 <= n_states <= MAX_STATES:
        raise ValueError(f"{name}: must hold 1 to {MAX_STATES} states, got {n_states}")
    rows: list[list[list[tuple]]] = []
    n_actions = None
    for state, actions in enumerate(states):
        actions = _entries(actions, f"{name}[{state}]")
        if n_actions is None:
            n_actions = len(actions)
            if n_actions == 0:
                raise ValueError(f"{name}[0]: must hold at least one action")
        if len(actions) != n_actions:
            raise ValueError(f"{name}[{state}]: has {len(actions)} actions, but {name}[0] has {n_actions}")
        row = []
        for action, outcomes in enumerate(actions):
            where = f"{name}[{state}][{action}]"
            outcomes = _entries(outcomes, where)
            if not 1 <= len(outcomes) <= MAX_OUTCOMES:
                raise ValueError(f"{where}: must hold 1 to {MAX_OUTCOMES} outcomes, got {len(outcomes)}")
            row.append([_outcome(outcome, f"{where}[{k}]", n_states) for k, outcome in enumerate(outcomes)])
            total = sum(outcome[0] for outcome in row[-1])
            if abs(total - 1.0) > ROW_SUM_TOLERANCE:
                raise ValueError(f"{where}: probabilities must sum to 1, got {total:.6g}")
        rows.append(row)
    n_outcomes = max(len(outcomes) for row in rows for outcomes in row)
    shape = (n_states, n_actions, n_outcomes)
    next_state = np.zeros(shape, dtype=np.int64)
    prob = np.zeros(shape)
    reward = np.zeros(shape)
    terminated = np.zeros(shape, dtype=bool)
    for state, row in enumerate(rows):
        for action, outcomes in enumerate(row):
            for k, (probability, successor, value, ends) in enumerate(outcomes):
                next_state[state, action, k] = successor
                prob[state, action, k] = probability
                reward[state, action, k] = value
                terminated[state, action, k] = ends
    return TransitionTable(next_state, prob, reward, terminated)


def transition_table_of_env(env) -> TransitionTable:
    """The validated table ``env.unwrapped.P`` of a Gymnasium environment (or anything shaped like one).

    Raises
    ------
    ValueError
        If ``env`` has no ``unwrapped.P`` (not a tabular environment), if the table is invalid
        (see :func:`read_transition_table`), or if its state or action count disagrees with a
        ``Discrete`` observation or action space.
    """
    unwrapped = getattr(env, "unwrapped", env)
    table = getattr(unwrapped, "P", None)
    if table is None:
        raise ValueError(
            f"env: {type(unwrapped).__name__} has no transition table unwrapped.P "
            "(only tabular environments such as FrozenLake, CliffWalking and Taxi have one)"
        )
    transitions = read_transition_table(table, name="env.unwrapped.P")
    for space_name, size in (("observation_space", transitions.n_states), ("action_space", transitions.n_actions)):
        declared = getattr(getattr(unwrapped, space_name, None), "n", None)
        if declared is not None and int(declared) != size:
            raise ValueError(f"env.unwrapped.{space_name}: has n = {int(declared)}, but env.unwrapped.P has {size}")
    return transitions
