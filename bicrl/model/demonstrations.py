"""Demonstrations (state-action pairs) and a Boltzmann demonstrator.

Whole trajectories, partial trajectories and disjoint pairs are all valid: the
Boltzmann likelihood only looks at the pairs. The optional ``trajectory`` ids are
kept for bookkeeping (plots, visitation counts, query rounds). The optional
``demonstrator`` ids say who demonstrated each pair, for a model with one rationality
per demonstrator (:func:`~bicrl.model.bicrl_model` with a ``beta_prior``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bicrl.demonstrator_checks import shared_trajectory
from bicrl.model.blocks import map_in_blocks
from bicrl.model.likelihood import boltzmann_policy, validate_beta
from bicrl.model.mdp import TabularMDP, validate_value_scale
from bicrl.model.planning import constrained_rewards, value_iteration
from bicrl.model.state_actions import constrained_action_rewards

__all__ = [
    "DemonstratorNames",
    "Demonstrations",
    "make_demonstrations",
    "simulate_boltzmann_demonstrations",
    "simulated_visit_counts",
    "state_visitation_counts",
    "validate_demonstrator_names",
]


class DemonstratorNames(tuple):
    """The demonstrators' names, in the order of their ids: a tuple of non-empty strings.

    Registered as a static pytree node, so that :class:`Demonstrations` stays a pytree of
    arrays (the names travel in the tree's structure, never as leaves under ``jit``).
    """


jax.tree_util.register_static(DemonstratorNames)


class Demonstrations(NamedTuple):
    """State-action pairs, in time order within each trajectory.

    Attributes
    ----------
    state : Array, shape (N,), int32
    action : Array, shape (N,), int32
    trajectory : Array, shape (N,), int32
        Trajectory id of each pair (for disjoint pairs any ids will do).
    demonstrator : Array, shape (N,), int32, or None
        Index into ``demonstrator_names`` of each pair's demonstrator; None (the default)
        for one demonstrator, whose pairs are all the data (an empty subtree: the pytree's
        leaves are then those of the three fields above alone).
    demonstrator_names : DemonstratorNames or None
        The ``D`` demonstrators' names (given with ``demonstrator``, else None).
    """

    state: jnp.ndarray
    action: jnp.ndarray
    trajectory: jnp.ndarray
    demonstrator: jnp.ndarray | None = None
    demonstrator_names: DemonstratorNames | None = None

    @property
    def n_demonstrators(self) -> int | None:
        """``D``, or None without a demonstrator column."""
        return None if self.demonstrator_names is None else len(self.demonstrator_names)

    @property
    def n_pairs(self) -> int:
        return self.state.shape[0]


_INT32_RANGE = (-(2**31), 2**31)


def _integer_ids(values, name: str, bounds: tuple[int, int] = _INT32_RANGE) -> np.ndarray:
    """``values`` as int64 ids in ``[low, high)``; ValueError naming ``name`` otherwise."""
    try:
        raw = np.asarray(values)
        # Booleans and strings would convert ("1" -> 1.0), but they are not ids.
        if raw.dtype.kind not in "iuf" and raw.size:
            raise TypeError(f"dtype {raw.dtype}")
        array = raw.astype(np.float64)
    except (TypeError, ValueError, OverflowError) as error:
        raise ValueError(f"{name} must be integer ids, got {values!r:.80}") from error
    if array.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    if np.any(array != np.round(array)):
        raise ValueError(f"{name} must hold integers, got {array[array != np.round(array)][0]}")
    # Checked before the cast, which would wrap ids beyond int64 (and int32 later) silently.
    low, high = bounds
    bad = (array < low) | (array >= high)
    if np.any(bad):
        index = int(np.argmax(bad))
        raise ValueError(f"{name} id {array[index]:.15g} (pair {index}) out of range [{low}, {high})")
    return array.astype(np.int64)


def _size(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r:.80}")
    return int(value)


def make_demonstrations(
    state,
    action,
    trajectory=None,
    *,
    n_states: int,
    n_actions: int,
    demonstrator=None,
    demonstrator_names=None,
) -> Demonstrations:
    """Validate state-action pairs and pack them as :class:`Demonstrations`.

    Parameters
    ----------
    state, action : array_like, shape (N,), int
        State ids in ``[0, n_states)`` and action ids in ``[0, n_actions)``.
    trajectory : array_like, shape (N,), int, optional
        Trajectory ids; by default all pairs belong to trajectory 0 (with ``demonstrator``:
        each demonstrator's pairs to one trajectory, whose id is the demonstrator's).
    n_states, n_actions : int
        Sizes of the MDP the pairs belong to.
    demonstrator : array_like, shape (N,), int, optional
        Each pair's demonstrator, an index into ``demonstrator_names``. A trajectory is one
        demonstrator's: two demonstrators' pairs under one trajectory id are refused.
    demonstrator_names : sequence of str, optional
        The ``D`` distinct, non-empty names; needed with ``demonstrator`` (and only with it).

    Raises
    ------
    ValueError
        On empty demonstrations, mismatched lengths, non-integer or out-of-range ids, a
        ``demonstrator`` without names (or names without it), empty, duplicated or
        non-string names, or a trajectory id shared by two demonstrators.
    """
    n_states, n_actions = _size(n_states, "n_states"), _size(n_actions, "n_actions")
    state_ids = _integer_ids(state, "state", (0, n_states))
    action_ids = _integer_ids(action, "action", (0, n_actions))
    if state_ids.size == 0:
        raise ValueError("demonstrations are empty: at least one state-action pair is needed")
    if action_ids.shape != state_ids.shape:
        raise ValueError(f"action has {action_ids.size} entries but state has {state_ids.size}")
    if (demonstrator is None) != (demonstrator_names is None):
        raise ValueError("demonstrator and demonstrator_names must be given together (or neither)")
    if demonstrator is not None:
        names = validate_demonstrator_names(demonstrator_names)
        demonstrator_ids = _integer_ids(demonstrator, "demonstrator", (0, len(names)))
        if demonstrator_ids.shape != state_ids.shape:
            raise ValueError(f"demonstrator has {demonstrator_ids.size} entries but state has {state_ids.size}")
    if trajectory is None:
        trajectory_ids = np.zeros_like(state_ids) if demonstrator is None else demonstrator_ids
    else:
        trajectory_ids = _integer_ids(trajectory, "trajectory")
    if trajectory_ids.shape != state_ids.shape:
        raise ValueError(f"trajectory has {trajectory_ids.size} entries but state has {state_ids.size}")
    if demonstrator is None:
        return Demonstrations(
            state=jnp.asarray(state_ids, jnp.int32),
            action=jnp.asarray(action_ids, jnp.int32),
            trajectory=jnp.asarray(trajectory_ids, jnp.int32),
        )
    shared = shared_trajectory(trajectory_ids, demonstrator_ids)
    if shared is not None:
        first, second = shared
        raise ValueError(
            f"trajectory {trajectory_ids[second]} holds pairs of demonstrators {names[demonstrator_ids[first]]!r} "
            f"(pair {first}) and {names[demonstrator_ids[second]]!r} (pair {second}): a trajectory is one "
            "demonstrator's"
        )
    return Demonstrations(
        state=jnp.asarray(state_ids, jnp.int32),
        action=jnp.asarray(action_ids, jnp.int32),
        trajectory=jnp.asarray(trajectory_ids, jnp.int32),
        demonstrator=jnp.asarray(demonstrator_ids, jnp.int32),
        demonstrator_names=names,
    )


def validate_demonstrator_names(names) -> DemonstratorNames:
    """``names`` as :class:`DemonstratorNames`: at least one, each a non-empty string without
    surrounding blanks, no two alike.

    Raises
    ------
    ValueError
        Naming the first bad name.
    """
    if isinstance(names, str) or not hasattr(names, "__iter__"):
        raise ValueError(f"demonstrator_names must be a sequence of strings, got {names!r:.80}")
    names = tuple(names)
    if not names:
        raise ValueError("demonstrator_names must name at least one demonstrator")
    for index, name in enumerate(names):
        if not isinstance(name, str) or not name or name != name.strip():
            raise ValueError(
                f"demonstrator_names[{index}] must be a non-empty string without surrounding blanks, got {name!r:.80}"
            )
    duplicated = sorted({name for name in names if names.count(name) > 1})
    if duplicated:
        raise ValueError(f"demonstrator_names: {duplicated[0]!r} appears twice")
    return DemonstratorNames(names)


def validate_demonstrations(demonstrations: Demonstrations, mdp: TabularMDP) -> Demonstrations:
    """Check (on the host) that ``demonstrations`` fit ``mdp``; return them re-validated."""
    if not isinstance(demonstrations, Demonstrations):
        raise ValueError(f"demonstrations must be a Demonstrations tuple, got {type(demonstrations).__name__}")
    return make_demonstrations(
        np.asarray(demonstrations.state),
        np.asarray(demonstrations.action),
        np.asarray(demonstrations.trajectory),
        n_states=mdp.n_states,
        n_actions=mdp.n_actions,
        demonstrator=None if demonstrations.demonstrator is None else np.asarray(demonstrations.demonstrator),
        demonstrator_names=demonstrations.demonstrator_names,
    )


def simulate_boltzmann_demonstrations(
    rng_key,
    mdp: TabularMDP,
    constraints,
    penalty,
    beta: float,
    n_trajectories: int,
    start_states,
    max_length: int | None = None,
) -> Demonstrations:
    """Roll out a Boltzmann-rational expert on the constrained MDP ``M_{C, r_p}``.

    Each trajectory starts in a state drawn uniformly from ``start_states``, picks
    actions with probability ``softmax(beta * Q(s, .))`` and ends on reaching a
    terminal state; the terminal state itself contributes no pair. A trajectory still
    running after ``max_length`` pairs is cut there (a partial trajectory is valid data).

    Parameters
    ----------
    rng_key : jax.random key
    mdp : TabularMDP
    constraints : array_like, shape (S,) or (S, A), 0/1
        The expert's true constraint states, or (state-action constraints) its true
        constrained (state, action) pairs, whose reward is the penalty.
    penalty : float
        The expert's true penalty ``r_p``.
    beta : float
        Rationality.
    n_trajectories : int
    start_states : array_like, shape (n_start,), int
    max_length : int, optional
        Defaults to ``10 * S``.

    Returns
    -------
    Demonstrations
    """
    if not isinstance(n_trajectories, (int, np.integer)) or n_trajectories < 1:
        raise ValueError(f"n_trajectories must be a positive integer, got {n_trajectories!r}")
    beta = validate_beta(beta)
    penalty_value = np.asarray(penalty, dtype=np.float64)
    if penalty_value.shape != () or not np.isfinite(penalty_value):
        raise ValueError(f"penalty must be one finite number, got {penalty!r:.80}")
    validate_value_scale([penalty_value], float(mdp.gamma), name="penalty")
    start_ids = _integer_ids(np.atleast_1d(start_states), "start_states")
    if start_ids.size == 0 or np.any((start_ids < 0) | (start_ids >= mdp.n_states)):
        raise ValueError(f"start_states must be non-empty ids in [0, {mdp.n_states}), got {start_ids.tolist()}")
    constraint_mask = np.asarray(constraints)
    if constraint_mask.shape not in ((mdp.n_states,), (mdp.n_states, mdp.n_actions)):
        raise ValueError(
            f"constraints must have shape ({mdp.n_states},) or ({mdp.n_states}, {mdp.n_actions}), "
            f"got {constraint_mask.shape}"
        )
    max_length = 10 * mdp.n_states if max_length is None else int(max_length)

    states, actions, alive, converged = _simulate(
        rng_key,
        mdp,
        jnp.asarray(constraint_mask),
        jnp.asarray(penalty, mdp.rewards.dtype),
        beta,
        jnp.asarray(start_ids),
        n_trajectories=int(n_trajectories),
        max_length=max_length,
    )
    if not bool(converged):
        raise ValueError("value iteration did not converge for the expert's MDP")
    states, actions, alive = np.asarray(states), np.asarray(actions), np.asarray(alive)
    trajectory_ids = np.broadcast_to(np.arange(n_trajectories)[:, None], alive.shape)
    return Demonstrations(
        state=jnp.asarray(states[alive], jnp.int32),
        action=jnp.asarray(actions[alive], jnp.int32),
        trajectory=jnp.asarray(trajectory_ids[alive], jnp.int32),
    )


@functools.partial(jax.jit, static_argnames=("n_trajectories", "max_length"))
def _simulate(rng_key, mdp, constraints, penalty, beta, start_states, n_trajectories, max_length):
    """The expert's policy and its rollouts, in one compilation (eagerly, each op would compile apart)."""
    if constraints.ndim == 2:  # state-action bits: a reward per (state, action)
        rewards = constrained_action_rewards(mdp.rewards, constraints, penalty)
    else:
        rewards = constrained_rewards(mdp.rewards, constraints, penalty)
    solution = value_iteration(mdp, rewards)
    policy = boltzmann_policy(solution.q_values, beta)
    states, actions, alive = _rollout(rng_key, mdp, policy, start_states, n_trajectories, max_length)
    return states, actions, alive, solution.converged


def _last_positive_index(probabilities):
    """Index of the last entry > 0 along the last axis."""
    size = probabilities.shape[-1]
    return size - 1 - jnp.argmax(probabilities[..., ::-1] > 0, axis=-1)


def _rollout(rng_key, mdp, policy, start_states, n_trajectories, max_length):
    """Simulate ``(n_trajectories, max_length)`` steps; ``alive`` marks real pairs.

    Actions and successors are drawn by inverse-CDF lookup of uniforms drawn up front:
    exact, and it keeps the random-number generator out of the scan body (whose
    compilation it would otherwise dominate).
    """
    key_start, key_steps = jax.random.split(rng_key)
    first = start_states[jax.random.randint(key_start, (n_trajectories,), 0, start_states.shape[0])]
    uniforms = jax.random.uniform(key_steps, (max_length, 2, n_trajectories), dtype=policy.dtype)
    policy_cdf = jnp.cumsum(policy, axis=-1)
    successor_cdf = jnp.cumsum(mdp.prob, axis=-1)
    # A uniform above a CDF's rounded total must still land on an entry of positive probability.
    last_action = _last_positive_index(policy)
    last_successor = _last_positive_index(mdp.prob)

    def step(carry, uniform):
        state, running = carry
        running = running & ~mdp.terminal[state]
        action = jnp.minimum(jnp.sum(policy_cdf[state] <= uniform[0][:, None], axis=-1), last_action[state])
        successor = jnp.sum(successor_cdf[state, action] <= uniform[1][:, None], axis=-1)
        next_state = mdp.next_state[state, action, jnp.minimum(successor, last_successor[state, action])]
        return (jnp.where(running, next_state, state), running), (state, action, running)

    _, (states, actions, alive) = jax.lax.scan(step, (first, jnp.ones(n_trajectories, bool)), uniforms)
    return states.T, actions.T, alive.T


def simulated_visit_counts(
    rng_key, mdp: TabularMDP, constraints, penalty, beta: float, start_states, n_trajectories: int, max_length=None
):
    """Visit counts of Boltzmann rollouts under each of ``D`` draws of ``(constraints, penalty)``.

    The rollouts of :func:`simulate_boltzmann_demonstrations` (without its checks: the
    draws come from a posterior), ``n_trajectories`` per draw from ``start_states``
    (uniformly, so that passing the observed trajectories' first states reproduces their
    start frequencies), eight draws at a time (:func:`~bicrl.model.blocks.map_in_blocks`).

    Parameters
    ----------
    rng_key : jax.random key
    mdp : TabularMDP
    constraints : Array, shape (D, S), 0/1
    penalty : Array, shape (D,)
    beta : float or Array, shape (D,)
        One rationality for every draw, or each draw's (a latent ``beta``).
    start_states : Array, shape (n_start,), int
    n_trajectories : int
    max_length : int, optional
        Defaults to ``10 * S``.

    Returns
    -------
    counts : numpy.ndarray, shape (D, S), int
        Pairs in each state (the terminal state of a trajectory contributes none).
    converged : numpy.ndarray, shape (D,), bool
        Whether value iteration converged at each draw.
    """
    max_length = 10 * mdp.n_states if max_length is None else int(max_length)
    n_trajectories = int(n_trajectories)
    # Rolled out as a power of two of trajectories and counted over the first n_trajectories,
    # in blocks of 8 draws: the program depends on the MDP and that power only, not on the data.
    n_rolled = 1 << max(n_trajectories - 1, 0).bit_length()
    starts = jnp.asarray(start_states)

    def block_counts(keys, bits, values, *betas):
        # One beta per draw where the rationality was latent; else the run's one beta, a constant.
        def one_draw(key, constraints_of_draw, penalty_of_draw, beta_of_draw=beta):
            states, _, alive, converged = _simulate(
                key,
                mdp,
                constraints_of_draw,
                penalty_of_draw,
                beta_of_draw,
                starts,
                n_trajectories=n_rolled,
                max_length=max_length,
            )
            counted = alive & (jnp.arange(n_rolled)[:, None] < n_trajectories)
            counts = (
                jnp.zeros(mdp.n_states, jnp.int32).at[states.reshape(-1)].add(counted.reshape(-1).astype(jnp.int32))
            )
            return counts, converged

        return jax.vmap(one_draw)(keys, bits, values, *betas)

    keys = np.asarray(jax.random.key_data(jax.random.split(rng_key, np.shape(penalty)[0])))
    dtype = np.asarray(mdp.rewards).dtype
    per_draw_beta = () if np.ndim(beta) == 0 else (np.asarray(beta, dtype),)
    counts, converged = map_in_blocks(
        jax.jit(lambda raw, bits, values, *betas: block_counts(jax.random.wrap_key_data(raw), bits, values, *betas)),
        keys,
        np.asarray(constraints, np.int32),
        np.asarray(penalty, dtype),
        *per_draw_beta,
        block=8,
    )
    return counts, converged


def state_visitation_counts(demonstrations: Demonstrations, n_states: int) -> np.ndarray:
    """Number of pairs in each state, shape (S,)."""
    return np.bincount(np.asarray(demonstrations.state), minlength=n_states)
