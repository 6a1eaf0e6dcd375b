"""Gymnasium's tabular environments as bicrl MDPs: :func:`tabular_mdp` and :func:`make_tabular_env`.

Any environment that exposes its dynamics as ``env.unwrapped.P`` (FrozenLake, CliffWalking,
Taxi) has a nominal :class:`~bicrl.model.mdp.TabularMDP`. Gymnasium pays a reward on each
*transition*, ``r(s, a, s')``, and ends an episode on a transition; bicrl's MDPs pay a reward
``R(s)`` on being *in* a state and end episodes in terminal *states*. The conversion, exact
where the environment's rewards depend only on the state entered:

- **Start states**: the states where ``env.unwrapped.initial_state_distrib`` is positive
  (or ``start_states``).
- **Terminal states**: the states an episode can reach (breadth-first from the start
  states, never continuing from a terminal state) only through transitions flagged
  ``terminated``. A state reached both ways is an error.
- **Rewards**: ``R(s')`` is the reward of every transition into ``s'`` from a reachable,
  non-terminal state; these must all agree, else the rewards depend on more than the state
  entered (the state left or the action, as in Taxi's -10 for an illegal pick-up) and you
  must choose state rewards yourself with ``rewards=``. A state no such transition enters
  gets 0: its reward adds the same to every ``Q(s, a)`` and changes no choice.

With these rewards bicrl's ``Q(s, a) = R(s) + gamma * Q_env(s, a)``, where ``Q_env`` is the
environment's own action value with discount ``gamma`` (bicrl counts the reward of the state
an action leaves, Gymnasium that of the state it enters). So a Boltzmann demonstrator of
rationality ``beta`` in bicrl's model is one of rationality ``beta * gamma`` in the
environment's. Gymnasium's environments have no discount: ``gamma`` is the model's choice.

Only :func:`make_tabular_env` imports Gymnasium (``pip install 'bicrl[gymnasium]'``); the
conversion reads the table and needs no Gymnasium.
"""

from __future__ import annotations

import inspect
import math
import numbers
from collections import deque

import numpy as np

from bicrl.envs.transition_table import TransitionTable, transition_table_of_env
from bicrl.model.environment import Environment
from bicrl.model.mdp import TabularMDP, mdp_from_successors

__all__ = [
    "MISSING_GYMNASIUM",
    "REFUSED_KWARGS",
    "environment_of_env",
    "environment_of_table",
    "import_gymnasium",
    "make_tabular_env",
    "start_states_of_env",
    "state_rewards_and_terminal",
    "tabular_mdp",
]

MISSING_GYMNASIUM = "needs the gymnasium package: pip install 'bicrl[gymnasium]'"
# Two rewards entering one state count as the same when this close (relative): tables are built in floats.
REWARD_TOLERANCE = 1e-9
# Keyword arguments that do not describe the MDP: a render mode opens windows or records frames.
REFUSED_KWARGS = ("render_mode",)


def import_gymnasium(purpose: str = "make_tabular_env"):
    """The ``gymnasium`` module.

    Parameters
    ----------
    purpose : str
        What needs it, for the message.

    Raises
    ------
    ModuleNotFoundError
        One line naming the extra, when Gymnasium is not installed.
    """
    try:
        import gymnasium
    except ImportError as error:
        raise ModuleNotFoundError(f"{purpose} {MISSING_GYMNASIUM}", name="gymnasium") from error
    return gymnasium


def start_states_of_env(env, n_states: int) -> np.ndarray:
    """The states where ``env.unwrapped.initial_state_distrib`` is positive.

    Parameters
    ----------
    env : gymnasium.Env
    n_states : int
        The number of states of its (validated) transition table.

    Returns
    -------
    ndarray, shape (n_start,), int64

    Raises
    ------
    ValueError
        If the environment has no such array, or it is not a distribution over its states.
    """
    unwrapped = getattr(env, "unwrapped", env)
    if not hasattr(unwrapped, "initial_state_distrib"):
        raise ValueError(f"env: {type(unwrapped).__name__} has no unwrapped.initial_state_distrib: pass start_states")
    try:
        distribution = np.asarray(unwrapped.initial_state_distrib, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError("env.unwrapped.initial_state_distrib: must be an array of numbers") from error
    if distribution.shape != (n_states,):
        raise ValueError(
            f"env.unwrapped.initial_state_distrib: must have shape ({n_states},) (one per state), "
            f"got {distribution.shape}"
        )
    if not np.all(np.isfinite(distribution)) or np.any(distribution < 0) or not math.isclose(distribution.sum(), 1.0):
        raise ValueError("env.unwrapped.initial_state_distrib: must be finite, >= 0 and sum to 1")
    return np.flatnonzero(distribution > 0).astype(np.int64)


def _checked_start_states(start_states, n_states: int) -> np.ndarray:
    states = list(np.asarray(start_states).reshape(-1))
    if not states:
        raise ValueError("start_states: must name at least one state")
    for state in states:
        if isinstance(state, (bool, np.bool_)) or not isinstance(state, numbers.Integral):
            raise ValueError(f"start_states: must hold integer state ids, got {state!r:.80}")
        if not 0 <= int(state) < n_states:
            raise ValueError(f"start_states: state id {int(state)} out of range [0, {n_states})")
    return np.asarray(states, dtype=np.int64)


def state_rewards_and_terminal(
    table: TransitionTable, start_states, check_rewards: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """bicrl's state rewards and terminal states of a transition table (the rules in the module docstring).

    Parameters
    ----------
    table : TransitionTable
        Arrays of shape (S, A, K).
    start_states : array_like of int, shape (n_start,)
    check_rewards : bool
        Whether two different rewards entering one state are an error (False when the caller
        replaces the rewards anyway).

    Returns
    -------
    rewards : ndarray, shape (S,), float64
    terminal : ndarray, shape (S,), bool

    Raises
    ------
    ValueError
        If a reachable state is entered both by an ending and by a continuing transition, or
        entered with two different rewards and ``check_rewards`` (the message names both transitions).
    """
    n_states = table.n_states
    # Per state: the first transition entering it, as (reward, terminated, "P[s][a][k]"), for the checks and messages.
    entered: dict[int, tuple[float, bool, str]] = {}
    expanded = np.zeros(n_states, dtype=bool)
    queue = deque(int(state) for state in start_states)
    for state in queue:
        expanded[state] = True
    while queue:
        state = queue.popleft()
        for action, k in zip(*np.nonzero(table.prob[state] > 0), strict=True):
            successor = int(table.next_state[state, action, k])
            reward = float(table.reward[state, action, k])
            ends = bool(table.terminated[state, action, k])
            where = f"P[{state}][{action}][{k}]"
            if successor not in entered:
                entered[successor] = (reward, ends, where)
            else:
                first_reward, first_ends, first_where = entered[successor]
                if ends != first_ends:
                    raise ValueError(
                        f"env.unwrapped.P: state {successor} is entered by a transition that ends the episode "
                        f"and by one that does not ({first_where} and {where}): bicrl's terminal states are states"
                    )
                if check_rewards and not math.isclose(
                    reward, first_reward, rel_tol=REWARD_TOLERANCE, abs_tol=REWARD_TOLERANCE
                ):
                    raise ValueError(
                        f"env.unwrapped.P: state {successor} is entered with reward {first_reward:g} ({first_where}) "
                        f"and {reward:g} ({where}): the rewards depend on more than the state entered, and bicrl's "
                        f"are state rewards: choose them with rewards ({n_states} numbers)"
                    )
            if not ends and not expanded[successor]:
                expanded[successor] = True
                queue.append(successor)
    rewards = np.zeros(n_states)
    terminal = np.zeros(n_states, dtype=bool)
    for state, (reward, ends, _) in entered.items():
        rewards[state] = reward
        terminal[state] = ends
    if np.any(terminal[np.asarray(start_states, dtype=np.int64)]):
        state = int(np.asarray(start_states)[terminal[np.asarray(start_states, dtype=np.int64)]][0])
        raise ValueError(f"env.unwrapped.P: start state {state} is entered only by transitions that end the episode")
    return rewards, terminal


def environment_of_table(table: TransitionTable, start_states, gamma: float = 0.95, rewards=None) -> Environment:
    """A validated transition table as an :class:`~bicrl.model.environment.Environment` (no truth, no grid).

    Parameters
    ----------
    table : TransitionTable
        Arrays of shape (S, A, K).
    start_states : array_like of int, shape (n_start,)
    gamma : float
        The model's discount factor, in (0, 1).
    rewards : array_like, shape (S,), optional
        State rewards to use instead of those read from the table.

    Raises
    ------
    ValueError
        As :func:`state_rewards_and_terminal` and :func:`~bicrl.model.mdp.mdp_from_successors`.
    """
    starts = _checked_start_states(start_states, table.n_states)
    read_rewards, terminal = state_rewards_and_terminal(table, starts, check_rewards=rewards is None)
    # mdp_from_successors checks the shape (S,) and finiteness of given rewards, and gamma.
    mdp = mdp_from_successors(
        table.next_state, table.prob, read_rewards if rewards is None else rewards, terminal, gamma
    )
    return Environment(mdp=mdp, start_states=starts)


def tabular_mdp(env, gamma: float = 0.95, rewards=None, start_states=None) -> TabularMDP:
    """The nominal MDP of a Gymnasium environment that exposes ``env.unwrapped.P``.

    Parameters
    ----------
    env : gymnasium.Env
        FrozenLake, CliffWalking, Taxi or any environment with ``unwrapped.P``, read as
        untrusted (:func:`~bicrl.envs.transition_table.read_transition_table`).
    gamma : float
        The model's discount factor, in (0, 1).
    rewards : array_like, shape (S,), optional
        State rewards to use instead of those read from the table (needed when the table's
        rewards depend on more than the state entered, e.g. Taxi).
    start_states : array_like of int, optional
        Where episodes start (default: the support of ``unwrapped.initial_state_distrib``).

    Returns
    -------
    TabularMDP
        ``next_state``, ``prob`` of shape (S, A, K) with the table's outcomes in its order
        (``K`` = the most outcomes of any pair), state rewards and terminal states as in the
        module docstring.

    Raises
    ------
    ValueError
        On an invalid table, rewards or start states (the message names the entry), or
        rewards that depend on more than the state entered while ``rewards`` is not given.
    """
    return environment_of_env(env, gamma=gamma, rewards=rewards, start_states=start_states).mdp


def environment_of_env(env, gamma: float = 0.95, rewards=None, start_states=None) -> Environment:
    """:func:`tabular_mdp` with its start states, as an :class:`~bicrl.model.environment.Environment`.

    The states are the environment's ids (no grid shape: the action ids are Gymnasium's, not
    those of :func:`bicrl.model.gridworld`) and the truth is unknown.
    """
    table = transition_table_of_env(env)
    starts = start_states_of_env(env, table.n_states) if start_states is None else start_states
    return environment_of_table(table, starts, gamma=gamma, rewards=rewards)


def _check_kwargs(gymnasium, env_id: str, kwargs: dict) -> None:
    """Each keyword must be a parameter of the environment's constructor, its value a scalar of the default's type."""
    spec = gymnasium.spec(env_id)
    parameters = inspect.signature(gymnasium.envs.registration.load_env_creator(spec.entry_point)).parameters
    defaults = {name: parameter.default for name, parameter in parameters.items() if name != "self"}
    defaults.update(spec.kwargs)  # the id's own settings (CliffWalkingSlippery-v1: is_slippery True)
    for key, value in kwargs.items():
        if key in REFUSED_KWARGS:
            raise ValueError(f"kwargs: {key}: refused (it does not describe the MDP)")
        if key not in defaults:
            allowed = ", ".join(name for name in defaults if name not in REFUSED_KWARGS)
            raise ValueError(f"kwargs: {key!r:.80}: not a parameter of {env_id} (allowed: {allowed})")
        if value is not None and not isinstance(value, (bool, int, float, str)):
            raise ValueError(f"kwargs: {key}: must be a JSON scalar (number, string, bool or null), got {value!r:.80}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"kwargs: {key}: must be finite, got {value!r}")
        default = defaults[key]
        if isinstance(default, bool) and not isinstance(value, bool):
            raise ValueError(f"kwargs: {key}: must be true or false (default {default}), got {value!r:.80}")
        if is_number_type(default) and not is_number_type(value):
            raise ValueError(f"kwargs: {key}: must be a number (default {default}), got {value!r:.80}")
        if isinstance(default, str) and not isinstance(value, str):
            raise ValueError(f"kwargs: {key}: must be a string (default {default!r}), got {value!r:.80}")


def is_number_type(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def make_tabular_env(env_id: str, kwargs: dict | None = None):
    """``gymnasium.make(env_id, **kwargs)`` for one of Gymnasium's own toy-text environments with a ``P``.

    Parameters
    ----------
    env_id : str
        A registered id whose entry point is in ``gymnasium.envs.toy_text`` (``"CliffWalking-v1"``,
        ``"FrozenLake-v1"``, ``"Taxi-v4"``, ...): an id from a file is untrusted, and making any
        other id could import and run arbitrary plug-in code.
    kwargs : dict, optional
        The environment's keyword arguments, JSON scalars only (``render_mode`` refused).

    Returns
    -------
    gymnasium.Env

    Raises
    ------
    ModuleNotFoundError
        When Gymnasium is not installed (:data:`MISSING_GYMNASIUM`).
    ValueError
        ``"id: ..."`` for an unknown id, one outside the toy-text environments or one whose
        environment has no ``unwrapped.P``; ``"kwargs: ..."`` for a non-scalar or refused
        value, or arguments the environment rejects.
    """
    gymnasium = import_gymnasium()
    kwargs = {} if kwargs is None else kwargs
    if not isinstance(env_id, str):
        raise ValueError(f"id: must be a string, got {env_id!r:.80}")
    if not isinstance(kwargs, dict):
        raise ValueError(f"kwargs: must be an object of keyword arguments, got {kwargs!r:.80}")
    tabular_ids = sorted(
        name
        for name, spec in gymnasium.registry.items()
        if isinstance(spec.entry_point, str) and spec.entry_point.startswith("gymnasium.envs.toy_text")
    )
    if env_id not in tabular_ids:
        raise ValueError(
            f"id: {env_id!r:.80} is not one of Gymnasium's toy-text environments ({', '.join(tabular_ids)})"
        )
    _check_kwargs(gymnasium, env_id, kwargs)
    try:
        env = gymnasium.make(env_id, disable_env_checker=True, **kwargs)
    except Exception as error:  # an environment's constructor may raise anything on bad arguments
        message = str(error).splitlines()[0] if str(error) else ""
        raise ValueError(f"kwargs: {env_id} refuses {kwargs!r:.200}: {type(error).__name__} {message:.200}") from error
    if getattr(env.unwrapped, "P", None) is None:
        env.close()
        raise ValueError(f"id: {env_id} has no transition table unwrapped.P (not a tabular environment)")
    return env
