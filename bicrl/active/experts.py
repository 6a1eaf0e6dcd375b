"""The expert of active learning: who answers a query.

An expert is any callable ``expert(state, n, rng_key) -> actions`` (``n`` action ids):
:func:`boltzmann_expert` simulates one from known constraints, :func:`replay_expert`
answers from a recorded run (a :class:`~bicrl.io.queries.QueryRecord`, which
:func:`bicrl.io.read_queries` reads back and which is re-exported here);
:func:`checked_answer` is how the loop refuses a bad answer.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from bicrl.io.queries import QueryRecord
from bicrl.model.likelihood import boltzmann_policy
from bicrl.model.mdp import TabularMDP
from bicrl.model.planning import constrained_rewards, value_iteration

__all__ = ["Expert", "QueryRecord", "boltzmann_expert", "checked_answer", "replay_expert"]

Expert = Callable[[int, int, jax.Array], np.ndarray]


def boltzmann_expert(mdp: TabularMDP, constraints, penalty, beta: float = 1.0) -> Expert:
    """A simulated expert: Boltzmann-rational on the constrained MDP ``M_{C, r_p}``.

    Parameters
    ----------
    mdp : TabularMDP
    constraints : array_like, shape (S,), 0/1 or bool
        The expert's true constraint states.
    penalty : float
        The expert's true penalty.
    beta : float
        Its rationality (>= 0).

    Returns
    -------
    callable
        ``expert(state, n, rng_key) -> ndarray (n,) of int``: ``n`` independent actions drawn
        from ``softmax(beta Q(state, .))``.

    Raises
    ------
    ValueError
        On a bad argument, or if value iteration does not converge.
    """
    constraint_mask = np.asarray(constraints)
    if constraint_mask.shape != (mdp.n_states,) or not np.all((constraint_mask == 0) | (constraint_mask == 1)):
        raise ValueError(
            f"constraints must be 0/1 values of shape ({mdp.n_states},), got shape {constraint_mask.shape}"
        )
    penalty = float(penalty)
    if not np.isfinite(penalty):
        raise ValueError(f"penalty must be finite, got {penalty}")
    beta = float(beta)
    if not np.isfinite(beta) or beta < 0:
        raise ValueError(f"beta must be finite and >= 0, got {beta}")
    rewards = constrained_rewards(mdp.rewards, jnp.asarray(constraint_mask), jnp.asarray(penalty, mdp.rewards.dtype))
    solution = value_iteration(mdp, rewards)
    if not bool(solution.converged):
        raise ValueError("value iteration did not converge for the expert's MDP")
    log_policy = jnp.log(boltzmann_policy(solution.q_values, beta))
    n_states = mdp.n_states

    def expert(state, n, rng_key):
        state = _index(state, "state", n_states)
        n = _index(n, "n", None, minimum=1)
        return np.asarray(jax.random.categorical(rng_key, log_policy[state], shape=(n,)), dtype=np.int64)

    return expert


def replay_expert(queries: QueryRecord) -> Expert:
    """An expert that gives back the answers of a recorded run, round by round.

    The ``q``-th call returns the actions recorded for round ``q``. It checks that the state
    and the number of pairs asked for are the recorded ones, so replaying a run with other
    settings fails loudly instead of mixing answers.

    Raises
    ------
    ValueError
        (From the returned expert) when asked a state or count that the record does not hold.
    """
    rounds = np.asarray(queries.round, dtype=np.int64)
    states = np.asarray(queries.state, dtype=np.int64)
    actions = np.asarray(queries.action, dtype=np.int64)
    if not (rounds.shape == states.shape == actions.shape) or rounds.ndim != 1:
        raise ValueError("queries: round, state and action must be one-dimensional and of equal length")
    n_calls = [0]  # an expert may keep state: this one counts the rounds it has answered

    def expert(state, n, rng_key):
        del rng_key  # the answers are recorded
        n_calls[0] += 1
        round_ = n_calls[0]
        in_round = rounds == round_
        if not np.any(in_round):
            raise ValueError(
                f"replay: round {round_} was asked for, but the record ends at round {rounds.max(initial=0)}"
            )
        recorded_states = np.unique(states[in_round])
        if recorded_states.tolist() != [int(state)] or int(in_round.sum()) != int(n):
            raise ValueError(
                f"replay: round {round_} asked {int(n)} pairs at state {int(state)}, but the record holds "
                f"{int(in_round.sum())} pairs at state(s) {recorded_states.tolist()}"
            )
        return actions[in_round]

    return expert


def _index(value, name: str, bound: int | None, minimum: int = 0) -> int:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, np.integer))
        and not (
            isinstance(value, (np.ndarray, jax.Array))
            and np.ndim(value) == 0
            and np.issubdtype(value.dtype, np.integer)
        )
    ):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if bound is None and value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value}")
    if bound is not None and not minimum <= value < bound:
        raise ValueError(f"{name} must lie in [{minimum}, {bound}), got {value}")
    return value


def checked_answer(answer, n: int, n_actions: int, state: int) -> np.ndarray:
    try:
        actions = np.asarray(answer)
    except (TypeError, ValueError) as error:
        raise ValueError(f"expert: returned {answer!r:.60} for state {state}, not an array of action ids") from error
    if actions.shape != (n,) or not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(
            f"expert: must return {n} integer action ids for state {state}, "
            f"got {actions.dtype} of shape {actions.shape}"
        )
    if np.any((actions < 0) | (actions >= n_actions)):
        raise ValueError(f"expert: returned an action outside [0, {n_actions}) for state {state}")
    return actions.astype(np.int64)
