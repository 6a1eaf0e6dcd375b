"""Several tasks, one posterior: the disjoint union of the tasks' MDPs, with shared constraint bits.

Tasks that share constraints (the same grid with different goals, or layouts described by
the same features) are one BICRL problem on the **disjoint union** of their MDPs: ``T``
tasks of ``S_t`` states each become one MDP of ``sum_t S_t`` states, task-major (state ``s``
of task ``t`` is ``offset_t + s``, ``offset_t = S_0 + ... + S_{t-1}``), with no transition
between tasks. Value iteration on the union is the tasks' own solves side by side, so the
union's Boltzmann log-likelihood of the tasks' demonstrations (each mapped to its task's
states) is the sum of the tasks' log-likelihoods.

The constraint bits are shared through feature constraints (:mod:`bicrl.model.features`):

- tasks on one state space (equal ``S``, no features given): the union's feature matrix is
  ``T`` stacked ``S x S`` identities, so that bit ``s`` constrains state ``s`` of every task
  and ``constraints`` has one bit per state of the shared grid;
- tasks with features (one ``(S_t, K)`` matrix each, the same K features): the stacked
  matrices, so that bit ``k`` constrains feature ``k`` wherever it is present in any task.

By default the penalty is one, shared by the tasks: every kernel that samples feature
constraints (registry flag ``feature_constraints``) samples the union unchanged. With
``task_penalties="hierarchical"`` each task has its own penalty, ``penalty`` of shape (T,)
inside ``plate("task", T)``, under a hierarchical prior: a shared location
``penalty_location ~ penalty_prior`` and spread ``penalty_spread ~ penalty_spread_prior``,
and given them each ``penalty[t] ~ TruncatedNormal(location, spread, high=0)``
(:func:`~bicrl.model.bicrl_model`); a constrained state of task ``t`` gets ``penalty[t]``.
Only the kernels with the registry flag ``task_penalties`` sample it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bicrl.model.demonstrations import Demonstrations, make_demonstrations
from bicrl.model.features import validate_features
from bicrl.model.mdp import TabularMDP, mdp_from_successors

__all__ = ["TASK_PENALTIES", "TaskUnion", "make_multitask_problem", "union_demonstrations", "union_of_tasks"]

# The ways the tasks' penalties relate: one shared penalty (the default), or one per task
# under a hierarchical prior. The command line's --task-penalties offers these.
TASK_PENALTIES = ("shared", "hierarchical")


class TaskUnion(NamedTuple):
    """The disjoint union of ``T`` tasks' MDPs and the features that share their bits.

    Attributes
    ----------
    mdp : TabularMDP
        ``sum_t S_t`` states, task-major, no transition between tasks.
    features : ndarray, shape (sum_t S_t, K), int32
        Stacked identities (``K = S``) for tasks on one state space, else the tasks'
        stacked feature matrices.
    offsets : tuple of T int
        The union id of each task's state 0.
    n_states : tuple of T int
        Each task's state count.
    """

    mdp: TabularMDP
    features: np.ndarray
    offsets: tuple
    n_states: tuple

    @property
    def n_tasks(self) -> int:
        return len(self.offsets)

    def task_states(self, task: int) -> np.ndarray:
        """The union ids of task ``task``'s states, shape (S_t,)."""
        return self.offsets[task] + np.arange(self.n_states[task])

    def membership(self) -> np.ndarray:
        """``membership[s, t] = 1`` where union state ``s`` belongs to task ``t``, shape (sum_t S_t, T), int32."""
        task_of_state = np.repeat(np.arange(self.n_tasks), self.n_states)
        return np.eye(self.n_tasks, dtype=np.int32)[task_of_state]


def union_of_tasks(mdps, features=None, names=None) -> TaskUnion:
    """The disjoint union of the tasks' MDPs, its bits shared by state or by feature.

    Parameters
    ----------
    mdps : sequence of T >= 1 TabularMDP
        The same action count and discount in every task; without ``features`` the same
        state count too.
    features : sequence of T arrays, shape (S_t, K), 0/1, optional
        Each task's feature matrix (the same K features, in the same order). Default None:
        the tasks share one state space and bit ``s`` is state ``s`` of every task.
    names : sequence of T str, optional
        The tasks' names in error messages (e.g. their files); default ``"task 0"`` ...

    Returns
    -------
    TaskUnion

    Raises
    ------
    ValueError
        Naming the task and the field that differs from task 0's: ``n_states`` (without
        features), ``n_actions``, ``gamma``, ``features`` (columns); or an empty ``mdps``, an
        entry that is not a TabularMDP, ``features`` not one per task, a union of more than
        ``MAX_STATES`` states.
    """
    mdps = list(mdps)
    if not mdps:
        raise ValueError("mdps: at least one task is needed")
    names = [f"task {index}" for index in range(len(mdps))] if names is None else [str(name) for name in names]
    if len(names) != len(mdps):
        raise ValueError(f"names: {len(names)} names for {len(mdps)} tasks")
    for name, mdp in zip(names, mdps, strict=True):
        if not isinstance(mdp, TabularMDP):
            raise ValueError(f"{name}: mdp must be a TabularMDP, got {type(mdp).__name__}")
    first = mdps[0]
    for name, mdp in zip(names[1:], mdps[1:], strict=True):
        if mdp.n_actions != first.n_actions:
            raise ValueError(f"{name}: n_actions is {mdp.n_actions}, but {names[0]} has {first.n_actions}")
        if float(mdp.gamma) != float(first.gamma):
            raise ValueError(f"{name}: gamma is {float(mdp.gamma):g}, but {names[0]} has {float(first.gamma):g}")
        if features is None and mdp.n_states != first.n_states:
            raise ValueError(
                f"{name}: n_states is {mdp.n_states}, but {names[0]} has {first.n_states} (tasks that share "
                "constraint bits by state need one state space; give features otherwise)"
            )
    n_states = tuple(mdp.n_states for mdp in mdps)
    offsets = tuple(int(offset) for offset in np.concatenate([[0], np.cumsum(n_states)[:-1]]))
    union_features = _union_features(features, n_states, names)
    return TaskUnion(_union_mdp(mdps, offsets), union_features, offsets, n_states)


def _union_features(features, n_states, names) -> np.ndarray:
    """Stacked identities without ``features``, else the stacked, checked feature matrices."""
    if features is None:
        return np.tile(np.eye(n_states[0], dtype=np.int32), (len(n_states), 1))
    features = list(features)
    if len(features) != len(n_states):
        raise ValueError(f"features: {len(features)} matrices for {len(n_states)} tasks (one per task)")
    matrices = [
        validate_features(each, count, f"{name}: features")
        for name, each, count in zip(names, features, n_states, strict=True)
    ]
    for name, matrix in zip(names[1:], matrices[1:], strict=True):
        if matrix.shape[1] != matrices[0].shape[1]:
            raise ValueError(
                f"{name}: features has {matrix.shape[1]} columns, but {names[0]} has {matrices[0].shape[1]}"
            )
    return np.concatenate(matrices, axis=0)


def _union_mdp(mdps, offsets) -> TabularMDP:
    # Successor lists padded to the longest task's K (probability 0, pointing at state 0, as
    # mdp.py pads), each task's ids shifted by its offset: no transition leaves a task.
    n_successors = max(mdp.next_state.shape[-1] for mdp in mdps)
    next_states, probs = [], []
    for mdp, offset in zip(mdps, offsets, strict=True):
        next_state = np.asarray(mdp.next_state, np.int64) + offset
        prob = np.asarray(mdp.prob, np.float64)
        padding = n_successors - next_state.shape[-1]
        next_state = np.pad(next_state, ((0, 0), (0, 0), (0, padding)))
        prob = np.pad(prob, ((0, 0), (0, 0), (0, padding)))
        next_states.append(np.where(prob > 0, next_state, 0))
        probs.append(prob)
    return mdp_from_successors(
        np.concatenate(next_states),
        np.concatenate(probs),
        np.concatenate([np.asarray(mdp.rewards, np.float64) for mdp in mdps]),
        np.concatenate([np.asarray(mdp.terminal, bool) for mdp in mdps]),
        float(mdps[0].gamma),
    )


def union_demonstrations(union: TaskUnion, demonstrations) -> Demonstrations:
    """The tasks' demonstrations as pairs of the union: task ``t``'s state ``s`` becomes ``offset_t + s``.

    Parameters
    ----------
    union : TaskUnion
    demonstrations : sequence of T Demonstrations
        Task ``t``'s pairs, ids of its own MDP. Trajectory ids are renumbered so that no two
        tasks share one.

    Returns
    -------
    Demonstrations
        All pairs, task 0's first, without a demonstrator column.

    Raises
    ------
    ValueError
        Naming the task: not one Demonstrations per task, a state id outside its task, or a
        demonstrator column (one rationality per demonstrator across tasks is not implemented).
    """
    demonstrations = list(demonstrations)
    if len(demonstrations) != union.n_tasks:
        raise ValueError(f"demonstrations: {len(demonstrations)} sets for {union.n_tasks} tasks (one per task)")
    states, actions, trajectories = [], [], []
    next_trajectory = 0
    for task, each in enumerate(demonstrations):
        if not isinstance(each, Demonstrations):
            raise ValueError(f"demonstrations[{task}] must be a Demonstrations tuple, got {type(each).__name__}")
        if each.demonstrator is not None:
            raise ValueError(f"demonstrations[{task}]: a demonstrator column is not supported with several tasks")
        state = np.asarray(each.state, np.int64)
        if state.size and (state.min() < 0 or state.max() >= union.n_states[task]):
            raise ValueError(f"demonstrations[{task}]: state id out of range [0, {union.n_states[task]})")
        # Dense renumbering of the task's trajectory ids, after the previous tasks' ones.
        _, trajectory = np.unique(np.asarray(each.trajectory, np.int64), return_inverse=True)
        states.append(state + union.offsets[task])
        actions.append(np.asarray(each.action, np.int64))
        trajectories.append(trajectory.ravel() + next_trajectory)
        next_trajectory += int(trajectory.max(initial=-1)) + 1
    return make_demonstrations(
        np.concatenate(states),
        np.concatenate(actions),
        np.concatenate(trajectories),
        n_states=union.mdp.n_states,
        n_actions=union.mdp.n_actions,
    )


def make_multitask_problem(
    mdps,
    demonstrations,
    *,
    features=None,
    feature_names=None,
    names=None,
    task_penalties: str = "shared",
    penalty_spread_prior=None,
    **problem_options,
):
    """One :class:`~bicrl.model.problem.Problem` for several tasks that share constraint bits (and the penalty).

    Parameters
    ----------
    mdps : sequence of T TabularMDP
        See :func:`union_of_tasks`.
    demonstrations : sequence of T Demonstrations
        Task ``t``'s pairs, in its own state ids.
    features : sequence of T arrays, shape (S_t, K), optional
        See :func:`union_of_tasks`; default None (one bit per state of the shared state space).
    feature_names : sequence of K str, optional
        With ``features``; default ``"0" .. "K-1"`` (without ``features`` the bits are the
        states ``"0" .. "S-1"``: give a grid's shape to the ArviZ conversion for ``row, col``).
    names : sequence of T str, optional
        The tasks' names in error messages, and with per-task penalties the coordinate of
        ``penalty``'s ``task`` dim; default ``"task 0"`` ...
    task_penalties : {"shared", "hierarchical"}
        ``"shared"`` (the default): one penalty for every task, the problem exactly as without
        this argument. ``"hierarchical"``: one penalty per task, ``penalty`` of shape (T,),
        given the latent ``penalty_location`` (prior ``penalty_prior``) and
        ``penalty_spread`` (prior ``penalty_spread_prior``) each an independent
        ``TruncatedNormal(location, spread, high=0)``. Needs two or more tasks.
    penalty_spread_prior : numpyro Distribution, optional
        With ``task_penalties="hierarchical"`` only: scalar, continuous, positive support.
        Default ``HalfNormal(10)`` (:data:`~bicrl.model.priors.DEFAULT_PENALTY_SPREAD_PRIOR`).
    **problem_options
        ``beta``, ``penalty_prior``, ``constraint_prior``, ``beta_prior``: as in
        :func:`~bicrl.model.problem.make_problem` (one of each, shared by the tasks; with
        per-task penalties ``penalty_prior`` is the prior of their location).

    Returns
    -------
    (Problem, TaskUnion)
        The problem on the union MDP with its feature matrix, and the union (to map states
        and demonstrations back to tasks).

    Raises
    ------
    ValueError
        As :func:`union_of_tasks`, :func:`union_demonstrations` and
        :func:`~bicrl.model.problem.make_problem`; ``feature_names`` without ``features``;
        ``constraint_on`` or ``beta_scale_prior`` (not for several tasks); ``task_penalties``
        not one of :data:`TASK_PENALTIES`, ``"hierarchical"`` with one task, a
        ``penalty_spread_prior`` without it or not of positive support.
    """
    from bicrl.model.priors import validate_spread_prior
    from bicrl.model.problem import make_problem

    for option in ("constraint_on", "beta_scale_prior"):
        if option in problem_options:
            raise ValueError(f"{option}: not supported with several tasks")
    if features is None and feature_names is not None:
        raise ValueError("feature_names given without features")
    if task_penalties not in TASK_PENALTIES:
        raise ValueError(f"task_penalties must be one of {TASK_PENALTIES}, got {task_penalties!r}")
    if penalty_spread_prior is not None:
        if task_penalties != "hierarchical":
            raise ValueError("penalty_spread_prior needs task_penalties='hierarchical' (one penalty per task)")
        penalty_spread_prior = validate_spread_prior(penalty_spread_prior)
    union = union_of_tasks(mdps, features, names)
    if task_penalties == "hierarchical" and union.n_tasks < 2:
        raise ValueError(
            "task_penalties='hierarchical' needs two or more tasks (with one, its penalty and the prior's "
            "location cannot be told apart)"
        )
    if feature_names is None:
        feature_names = tuple(str(bit) for bit in range(union.features.shape[1]))
    problem = make_problem(
        union.mdp,
        union_demonstrations(union, demonstrations),
        features=union.features,
        feature_names=feature_names,
        **problem_options,
    )
    if task_penalties == "hierarchical":
        task_names = tuple(f"task {task}" for task in range(union.n_tasks)) if names is None else tuple(map(str, names))
        # Built here from the union, so valid by construction (make_problem validated the rest).
        problem = problem._replace(
            task_membership=union.membership(), task_names=task_names, penalty_spread_prior=penalty_spread_prior
        )
    return problem, union
