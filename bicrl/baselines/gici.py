"""GICI: greedy maximum-likelihood constraint inference (Scobee and Sastry, ICLR 2020).

The baseline of the paper's Table 1. The demonstrator is modelled by the finite-horizon
maximum-entropy trajectory distribution of :mod:`bicrl.baselines.maxent` (undiscounted
state rewards, at most ``T`` transitions; a state constraint set ``F`` removes every
trajectory that visits ``F`` and renormalises).

Forbidding a state ``c`` removes exactly the trajectories that visit ``c``, so the
demonstrations' log-likelihood (of those that avoid ``c``) rises by ``-log(1 - P(visit c))``:
the most likely constraint is the candidate whose visit probability (the probability mass
it eliminates) is largest. The max-ent model's forward pass gives every candidate's visit
probability at once; :func:`gici` adds the most likely constraint, one greedy step at a
time (Scobee and Sastry, Algorithm 2).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# The max-ent passes; the public ones are re-exported (they lived here before maxent had a module).
from bicrl.baselines.maxent import (
    _check_trajectories,
    _first_visit_probabilities,
    _log_partition,
    _split_trajectories,
    _tables,
    _trajectory_log_likelihoods,
    _validate_start_states,
    maxent_first_visit_probabilities,
    maxent_log_partition,
    maxent_trajectory_log_likelihoods,
)
from bicrl.model.demonstrations import Demonstrations, validate_demonstrations
from bicrl.model.environment import Environment
from bicrl.model.mdp import TabularMDP

__all__ = [
    "GICIResult",
    "gici",
    "maxent_first_visit_probabilities",
    "maxent_log_partition",
    "maxent_trajectory_log_likelihoods",
]


class GICIResult(NamedTuple):
    """Output of :func:`gici`.

    Attributes
    ----------
    constraints : ndarray, shape (S,), bool
        The inferred constraint states.
    order : ndarray, shape (n,), int
        The constraint states in the order they were added.
    eliminated_mass : ndarray, shape (n,)
        Visit probability of each added state under the model just before it was added
        (the probability mass its constraint eliminates).
    visit_probabilities : ndarray, shape (n, S)
        Row ``i``: the visit probability of every candidate at greedy step ``i``; NaN for
        states that were not candidates then (demonstrated, terminal or already forbidden).
    log_likelihoods : ndarray, shape (n + 1,)
        Mean demonstration log-likelihood per trajectory with 0, 1, ..., n constraints; its
        increments are the decreases of ``KL(empirical || model)``.
    horizon : int
        The horizon ``T`` used.
    """

    constraints: np.ndarray
    order: np.ndarray
    eliminated_mass: np.ndarray
    visit_probabilities: np.ndarray
    log_likelihoods: np.ndarray
    horizon: int


def _resolve_problem(environment_or_mdp, start_states):
    if isinstance(environment_or_mdp, Environment):
        mdp = environment_or_mdp.mdp
        if start_states is None:
            start_states = environment_or_mdp.start_states
    elif isinstance(environment_or_mdp, TabularMDP):
        mdp = environment_or_mdp
        if start_states is None:
            raise ValueError("start_states must be given when environment_or_mdp is a TabularMDP")
    else:
        raise ValueError(
            f"environment_or_mdp must be an Environment or a TabularMDP, got {type(environment_or_mdp).__name__}"
        )
    return mdp, _validate_start_states(start_states, mdp.n_states)


def _validate_horizon(horizon, trajectories) -> int:
    longest = max(states.size for states, _ in trajectories)
    if horizon is None:
        return longest
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    if horizon < longest:
        raise ValueError(f"horizon {horizon} is shorter than the longest demonstration ({longest} pairs)")
    return int(horizon)


def _validate_stopping_rule(n_constraints, kl_tolerance, n_candidates: int):
    if (n_constraints is None) == (kl_tolerance is None):
        raise ValueError("exactly one of n_constraints and kl_tolerance must be given")
    if n_constraints is not None:
        if isinstance(n_constraints, bool) or not isinstance(n_constraints, (int, np.integer)) or n_constraints < 0:
            raise ValueError(f"n_constraints must be a non-negative integer, got {n_constraints!r}")
        if n_constraints > n_candidates:
            raise ValueError(
                f"n_constraints = {n_constraints} exceeds the {n_candidates} candidate states "
                "(non-terminal states that no demonstration visits)"
            )
        return int(n_constraints), None
    try:
        kl_tolerance = float(kl_tolerance)
    except (TypeError, ValueError) as error:
        raise ValueError(f"kl_tolerance must be a positive number, got {kl_tolerance!r}") from error
    if not np.isfinite(kl_tolerance) or kl_tolerance <= 0:
        raise ValueError(f"kl_tolerance must be finite and > 0, got {kl_tolerance}")
    return None, kl_tolerance


def gici(
    environment_or_mdp,
    demonstrations: Demonstrations,
    start_states=None,
    *,
    n_constraints: int | None = None,
    kl_tolerance: float | None = None,
    horizon: int | None = None,
) -> GICIResult:
    """Greedy iterative constraint inference (Scobee and Sastry, 2020, Algorithm 2) on states.

    Candidates are the non-terminal states that no demonstration pair visits. Each greedy
    step computes every candidate's visit probability under the current constrained max-ent
    model (forward pass), forbids the candidate with the largest one (ties: lowest state id)
    and rebuilds the model (backward pass). Terminal states are never candidates: the state a
    demonstration ends in is not recorded as a pair.

    Parameters
    ----------
    environment_or_mdp : Environment or TabularMDP
    demonstrations : Demonstrations
        Whole trajectories (pairs in time order within each ``trajectory`` id), each starting
        in a start state; disjoint pairs do not fit GICI's trajectory model.
    start_states : array_like, shape (n_start,), int, optional
        The start distribution is uniform over these. Defaults to the environment's.
    n_constraints : int, optional
        Stop after this many constraints (the paper's Table 1 gives GICI the true number).
    kl_tolerance : float, optional
        Stop when the best constraint would decrease ``KL(empirical || model)`` (raise the mean
        demonstration log-likelihood per trajectory) by less than this (Scobee and Sastry's
        ``|delta KL| < epsilon``). Exactly one of ``n_constraints`` and ``kl_tolerance``.
    horizon : int, optional
        ``T``, the most transitions a model trajectory makes. Defaults to the longest
        demonstration (in pairs), the shortest horizon under which every demonstration has
        non-zero probability. A longer horizon moves mass to long trajectories whenever the
        per-step weight ``n_actions * exp(r)`` exceeds 1 (e.g. ``4 / e`` in a gridworld).

    Returns
    -------
    GICIResult

    Raises
    ------
    ValueError
        On a bad argument; if ``n_constraints`` exceeds the number of candidates (or of
        candidates that can be forbidden without giving a demonstration zero probability);
        if a demonstration has zero probability under the unconstrained model (a pair in a
        terminal state, a start outside ``start_states``, an impossible transition, a
        trajectory longer than ``horizon``).

    Notes
    -----
    The max-ent trajectory distribution ``P(xi) ~ exp(R(xi)) prod P(s' | s, a)`` is the exact
    maximum-entropy model only for deterministic dynamics; with stochastic dynamics it lets the
    demonstrator pick its transition outcomes (the usual approximation, as in the original
    paper). The successor of a demonstration's last pair is not observed: a demonstration whose
    last pair can move into a terminal state is taken to end there, any other to have been cut
    (its continuation within the horizon is summed over).

    GICI assumes the demonstrations satisfy every constraint: a demonstrated state is never a
    candidate (forbidding it would give that demonstration zero likelihood), so a true
    constraint that a noisy demonstration violates can never be inferred.
    """
    mdp, start_ids = _resolve_problem(environment_or_mdp, start_states)
    trajectories = _split_trajectories(validate_demonstrations(demonstrations, mdp))
    horizon = _validate_horizon(horizon, trajectories)
    tables = _tables(mdp, start_ids)
    n_states = mdp.n_states
    demonstrated = np.zeros(n_states, dtype=bool)
    demonstrated[np.concatenate([states for states, _ in trajectories])] = True
    candidate = ~demonstrated & ~tables.terminal
    n_constraints, kl_tolerance = _validate_stopping_rule(n_constraints, kl_tolerance, int(candidate.sum()))
    _check_trajectories(tables, trajectories, start_ids)

    forbidden = np.zeros(n_states, dtype=bool)
    log_z = _log_partition(tables, forbidden, horizon)
    log_likelihood = _trajectory_log_likelihoods(tables, trajectories, forbidden, log_z)
    if not np.all(np.isfinite(log_likelihood)):
        index = int(np.argmin(np.isfinite(log_likelihood)))
        raise ValueError(f"demonstrations: trajectory {index} has zero probability under the unconstrained model")
    log_likelihoods = [float(np.mean(log_likelihood))]
    order, eliminated_mass, visit_rows = [], [], []
    while n_constraints is None or len(order) < n_constraints:
        candidates = np.flatnonzero(candidate)
        if candidates.size == 0:
            break
        visit = _first_visit_probabilities(tables, forbidden, log_z, candidates)
        accepted = None
        # Greedy choice; a candidate whose constraint would zero a demonstration (only possible
        # through the unobserved last successor, or by trapping a state) is dropped for good:
        # more constraints only lower Z, so it stays infeasible.
        for position in np.lexsort((candidates, -visit)):
            trial = forbidden.copy()
            trial[candidates[position]] = True
            trial_log_z = _log_partition(tables, trial, horizon)
            trial_log_likelihood = _trajectory_log_likelihoods(tables, trajectories, trial, trial_log_z)
            candidate[candidates[position]] = False
            if np.all(np.isfinite(trial_log_likelihood)):
                accepted = position
                break
        if accepted is None:
            break
        gain = float(np.mean(trial_log_likelihood)) - log_likelihoods[-1]
        if kl_tolerance is not None and gain < kl_tolerance:
            break
        forbidden, log_z = trial, trial_log_z
        order.append(int(candidates[accepted]))
        eliminated_mass.append(float(visit[accepted]))
        row = np.full(n_states, np.nan)
        row[candidates] = visit
        visit_rows.append(row)
        log_likelihoods.append(float(np.mean(trial_log_likelihood)))
    if n_constraints is not None and len(order) < n_constraints:
        raise ValueError(
            f"n_constraints = {n_constraints}, but only {len(order)} candidate states can be forbidden "
            "without giving a demonstration zero probability"
        )
    return GICIResult(
        constraints=forbidden,
        order=np.asarray(order, dtype=np.int64),
        eliminated_mass=np.asarray(eliminated_mass, dtype=np.float64),
        visit_probabilities=np.asarray(visit_rows, dtype=np.float64).reshape(len(order), n_states),
        log_likelihoods=np.asarray(log_likelihoods),
        horizon=horizon,
    )
