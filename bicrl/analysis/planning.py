"""Safe planning from a posterior: the Bayes-optimal policy, a chance-constrained one, and their risks.

**Setting.** A posterior draw ``theta = (C, r_p)`` fixes the constrained reward
``R'_theta(s) = r_p if C_s else R(s)`` (:func:`~bicrl.model.planning.constrained_rewards`);
the transitions ``P`` do not depend on ``theta``. The agent commits to a policy before the
episode and does not learn ``theta`` during it (it sees states, not whether a state was
constrained); if it could see the penalties as it went, the problem would be a
Bayes-adaptive POMDP, not solved here.

**The Bayes-optimal policy is value iteration on the posterior-mean reward.** For any
policy ``pi`` (stationary or not) the law of the trajectory depends on ``pi`` and ``P``
only, so its posterior expected return is linear in the reward:

    E[V^pi_theta(s0) | D] = E^pi[sum_t gamma^t E[R'_theta(s_t) | D]] = V^pi_Rbar(s0),
    Rbar(s) = (1 - P(C_s = 1 | D)) R(s) + E[C_s r_p | D].

Maximising ``V^pi_Rbar`` is an ordinary MDP: value iteration on ``Rbar`` gives a
deterministic stationary policy that is optimal from every start at once, among all
policies (:func:`bayes_optimal_policy`). Averaging ``Q`` over draws is *not* Bayes-optimal:
``E[Q*_theta(s, a)]`` is the value of doing ``a`` and then following, in each draw, that
draw's own optimal policy, i.e. a policy that knows ``theta``; its mean of per-draw maxima
is at least the best achievable ``max_pi E[V^pi_theta]``, and its greedy policy heads for
choices that pay only to an agent that knows which draw holds
(``tests/analysis/test_planning.py`` has a six-state example where it picks the branch
of higher expected penalty, and an enumeration of all deterministic stationary policies
checking that :func:`bayes_optimal_policy` maximises the posterior expected return).

**Violation probability.** The probability that the policy's episode enters a constraint
state, under each draw and averaged over the draws, computed exactly in
:mod:`bicrl.analysis.policy_evaluation` (with its Monte Carlo standard error).

**Chance-constrained policy.** Wanted: the largest ``E[V^pi_theta(s0) | D]`` subject to
``P(violation from s0 | D) <= delta`` from every start. The violation probability is not
the value of a per-state cost in one Markov chain (which states absorb depends on
``theta``), so this is a constrained multi-model MDP, NP-hard in general, whose best policy
may need randomisation or memory. What :func:`chance_constrained_policy` does instead is a
Lagrangian search over one family of policies: ``pi_lambda``, greedy for value iteration on
``Rbar(s) - lambda P(C_s = 1 | D)`` (lambda times the expected discounted number of visits
to constraint states, a surrogate of the violation); ``lambda = 0`` is the Bayes-optimal
policy. Each candidate's posterior violation probability is computed exactly (per draw, as
above); ``lambda`` grows by factors of 4 from the reward scale until a candidate is
feasible, then is bisected between the last infeasible and the first feasible value; the
policy returned is the best feasible candidate evaluated (highest posterior expected
return: the violation need not fall monotonically in ``lambda``).

- *Guaranteed*: the returned policy's violation probability, averaged over the draws used,
  is at most ``delta`` from every start, when ``feasible`` is True.
- *Approximate*: that average is a Monte Carlo estimate of the posterior probability
  (``violation_mcse``), the posterior itself is the sampler's, and the policy need not be
  the best chance-constrained one (another policy, randomised or with memory, may meet
  ``delta`` with a higher return). When no ``lambda`` up to ``MAX_MULTIPLIER`` times the
  reward scale is feasible, ``feasible`` is False and the least risky candidate is returned.

Returns are discounted (the MDP's gamma); violations are counted over the whole episode,
undiscounted, until termination (or the horizon). Everything here is deterministic: the
draws are thinned evenly, no random number is drawn.

The module is about 400 lines because of this docstring (what is guaranteed and what is
not) and the chance-constrained search; the draws (:mod:`bicrl.analysis.posterior_draws`)
and the policy evaluation (:mod:`bicrl.analysis.policy_evaluation`) have modules of their own.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

# Re-exported: the draws and the evaluation lived here before they had modules of their own.
from bicrl.analysis.policy_evaluation import (
    MAX_DENSE_STATES,
    PolicyMetrics,
    evaluate_policy,
    policy_transition_matrix,
    policy_values,
    violation_probabilities,
)
from bicrl.analysis.posterior_draws import (
    DEFAULT_PLANNING_DRAWS,
    PosteriorDraws,
    check_draws,
    constraint_probabilities,
    expected_rewards,
    posterior_draws,
)
from bicrl.model.mdp import TabularMDP

__all__ = [
    "BISECTION_STEPS",
    "DEFAULT_PLANNING_DRAWS",
    "DEFAULT_RISK",
    "MAX_MULTIPLIER",
    "MAX_DENSE_STATES",
    "METHODS",
    "LagrangianCandidate",
    "PlannedPolicy",
    "PolicyMetrics",
    "PosteriorDraws",
    "bayes_optimal_policy",
    "chance_constrained_policy",
    "comparison_table",
    "constraint_probabilities",
    "evaluate_policy",
    "expected_rewards",
    "greedy_policy",
    "plan_policies",
    "plug_in_policy",
    "policy_transition_matrix",
    "policy_values",
    "posterior_draws",
    "violation_probabilities",
]

DEFAULT_RISK = 0.05
# lambda is searched up to this many times the reward scale before the risk is declared infeasible.
MAX_MULTIPLIER = 1e6
BISECTION_STEPS = 24

METHODS = {
    "bayes_optimal": "Bayes-optimal (posterior-mean reward)",
    "chance_constrained": "chance-constrained",
    "map": "MAP only",
    "mean_threshold": "posterior mean > 0.5",
    "truth": "true constraints (oracle)",
}
"""The policies :func:`plan_policies` makes, by name, with how the table calls them."""


class LagrangianCandidate(NamedTuple):
    """One policy ``pi_lambda`` evaluated by :func:`chance_constrained_policy`.

    ``expected_return`` is the mean over the start states, ``violation_probability`` the
    largest (the chance constraint holds from every start).
    """

    lagrange_multiplier: float
    expected_return: float
    violation_probability: float


class PlannedPolicy(NamedTuple):
    """A deterministic stationary policy, how it was made, and its metrics.

    Attributes
    ----------
    method : str
        A key of :data:`METHODS`.
    actions : ndarray, shape (S,), int
        The action in each state (terminal states: 0, never used).
    metrics : PolicyMetrics
    risk : float or None
        ``delta`` of a chance-constrained policy.
    lagrange_multiplier : float or None
        Its ``lambda``.
    feasible : bool or None
        Whether its violation probability is at most ``risk`` from every start.
    frontier : tuple of LagrangianCandidate
        Every candidate evaluated, in the order tried (chance-constrained only).
    """

    method: str
    actions: np.ndarray
    metrics: PolicyMetrics
    risk: float | None = None
    lagrange_multiplier: float | None = None
    feasible: bool | None = None
    frontier: tuple = ()


# --------------------------------------------------------------------------- planning


@functools.cache
def _greedy_solver():
    """``(mdp, rewards) -> (argmax_a Q, converged)``, jitted once (the MDP an argument: one compilation per shape)."""
    import jax
    import jax.numpy as jnp

    from bicrl.model.planning import value_iteration

    def solve(mdp, rewards):
        result = value_iteration(mdp, rewards)
        return jnp.argmax(result.q_values, axis=1), result.converged

    return jax.jit(solve)


def _greedy_planner(mdp: TabularMDP):
    """``rewards (S,) -> actions (S,)``: value iteration on ``mdp``, then argmax Q (checked on the host)."""
    import jax.numpy as jnp

    dtype = np.asarray(mdp.rewards).dtype
    solve = _greedy_solver()

    def plan(rewards) -> np.ndarray:
        rewards = np.asarray(rewards, dtype=np.float64)
        if rewards.shape != (mdp.n_states,) or not np.all(np.isfinite(rewards)):
            raise ValueError(f"rewards must be {mdp.n_states} finite numbers, got shape {rewards.shape}")
        actions, converged = solve(mdp, jnp.asarray(rewards, dtype=dtype))
        if not bool(converged):
            raise ValueError("value iteration did not converge on these rewards (rescale them, or use float64)")
        return np.asarray(actions, dtype=np.int64)

    return plan


def greedy_policy(mdp: TabularMDP, rewards) -> np.ndarray:
    """The greedy policy of value iteration on state rewards ``rewards``: ``argmax_a Q(s, a)``, shape (S,).

    Ties go to the lowest action id; terminal states get action 0 (their Q is their reward).

    Raises
    ------
    ValueError
        If ``rewards`` is not ``S`` finite numbers, or value iteration did not converge.
    """
    return _greedy_planner(mdp)(rewards)


def bayes_optimal_policy(mdp: TabularMDP, draws: PosteriorDraws) -> np.ndarray:
    """The Bayes-optimal policy: value iteration on :func:`expected_rewards` (see the module docstring)."""
    return greedy_policy(mdp, expected_rewards(mdp.rewards, draws))


def plug_in_policy(mdp: TabularMDP, constraints, penalty: float) -> np.ndarray:
    """The optimal policy of one point estimate ``(C, r_p)`` (the MAP, a thresholded mean, the truth)."""
    constraints = np.asarray(constraints, dtype=bool)
    if constraints.shape != (mdp.n_states,):
        raise ValueError(f"constraints must have shape ({mdp.n_states},), got {constraints.shape}")
    rewards = np.where(constraints, float(penalty), np.asarray(mdp.rewards, dtype=np.float64))
    return greedy_policy(mdp, rewards)


# --------------------------------------------------------------------------- chance constraint


def chance_constrained_policy(
    environment,
    draws: PosteriorDraws,
    risk: float,
    horizon: int | None = None,
    bisection_steps: int = BISECTION_STEPS,
) -> PlannedPolicy:
    """The best policy ``pi_lambda`` found whose posterior violation probability is <= ``risk`` from every start.

    ``pi_lambda`` is greedy for value iteration on ``Rbar - lambda P(C = 1 | D)``; see the
    module docstring for the search, what it guarantees and what it does not.

    Parameters
    ----------
    environment : Environment
    draws : PosteriorDraws
    risk : float
        ``delta`` in [0, 1].
    horizon : int, optional
        See :func:`violation_probabilities`.
    bisection_steps : int
        Bisections of ``lambda`` once a feasible value is bracketed.

    Returns
    -------
    PlannedPolicy
        ``method="chance_constrained"``, with ``risk``, ``lagrange_multiplier``,
        ``feasible`` and the ``frontier`` of candidates evaluated.

    Raises
    ------
    ValueError
        If ``risk`` is not a number in [0, 1].
    """
    if isinstance(risk, bool) or not isinstance(risk, (int, float, np.integer, np.floating)) or not 0 <= risk <= 1:
        raise ValueError(f"risk must be a number in [0, 1], got {risk!r}")
    mdp = environment.mdp
    check_draws(draws, mdp.n_states)
    starts = np.asarray(environment.start_states, dtype=np.int64)
    mean_reward = expected_rewards(mdp.rewards, draws)
    cost = constraint_probabilities(draws)
    plan = _greedy_planner(mdp)
    evaluated: dict[bytes, tuple[float, float]] = {}  # policy -> (mean return, max violation)
    candidates: list[tuple[LagrangianCandidate, np.ndarray]] = []

    def candidate(multiplier: float) -> bool:
        actions = plan(mean_reward - multiplier * cost)
        key = actions.tobytes()
        if key not in evaluated:  # a plateau of lambda gives the same policy: evaluate it once
            value = policy_values(mdp, actions, mean_reward)[starts].mean()
            violation = violation_probabilities(mdp, actions, draws.constraints, horizon)[:, starts].mean(axis=0)
            evaluated[key] = (float(value), float(violation.max()))
        value, violation = evaluated[key]
        candidates.append((LagrangianCandidate(float(multiplier), value, violation), actions))
        return violation <= risk

    scale = max(1.0, float(np.max(np.abs(mean_reward))))
    feasible = candidate(0.0)
    low, high = 0.0, scale
    while not feasible and high <= MAX_MULTIPLIER * scale:
        feasible = candidate(high)
        if not feasible:
            low, high = high, 4.0 * high
    if feasible and candidates[-1][0].lagrange_multiplier > 0:
        for _ in range(bisection_steps):
            middle = 0.5 * (low + high)
            if candidate(middle):
                high = middle
            else:
                low = middle
    frontier = tuple(entry for entry, _ in candidates)
    if feasible:
        # The best feasible candidate (the smallest lambda among equals).
        best = max(
            (entry for entry in candidates if entry[0].violation_probability <= risk),
            key=lambda entry: (entry[0].expected_return, -entry[0].lagrange_multiplier),
        )
    else:
        best = min(candidates, key=lambda entry: (entry[0].violation_probability, -entry[0].expected_return))
    chosen, actions = best
    return PlannedPolicy(
        method="chance_constrained",
        actions=actions,
        metrics=evaluate_policy(environment, draws, actions, horizon),
        risk=float(risk),
        lagrange_multiplier=chosen.lagrange_multiplier,
        feasible=bool(feasible),
        frontier=frontier,
    )


# --------------------------------------------------------------------------- the comparison


def plan_policies(
    environment,
    draws: PosteriorDraws,
    map_estimate: tuple | None = None,
    *,
    risk: float | None = None,
    horizon: int | None = None,
) -> dict[str, PlannedPolicy]:
    """The policies of :data:`METHODS` that the inputs allow, each evaluated on the same draws.

    Parameters
    ----------
    environment : Environment
    draws : PosteriorDraws
    map_estimate : (constraints, penalty), optional
        The MAP estimate, as :func:`bicrl.analysis.summary.map_constraints` returns it
        (constraints a DataArray over the state dims, or any array of shape (S,)): adds ``"map"``.
    risk : float, optional
        Adds ``"chance_constrained"`` with this ``delta``.
    horizon : int, optional
        See :func:`violation_probabilities`.

    Returns
    -------
    dict
        ``"bayes_optimal"``, ``"chance_constrained"`` (with ``risk``), ``"map"`` (with
        ``map_estimate``), ``"mean_threshold"`` (states with ``P(C_s = 1 | D) > 0.5``,
        penalty ``E[r_p | D]``) and ``"truth"`` (the true constraints and penalty, where
        known), in that order.
    """
    mdp = environment.mdp
    check_draws(draws, mdp.n_states)

    def planned(method, actions):
        return PlannedPolicy(method, actions, evaluate_policy(environment, draws, actions, horizon))

    policies = {"bayes_optimal": planned("bayes_optimal", bayes_optimal_policy(mdp, draws))}
    if risk is not None:
        policies["chance_constrained"] = chance_constrained_policy(environment, draws, risk, horizon)
    if map_estimate is not None:
        from bicrl.analysis.summary import state_vector

        constraints, penalty = map_estimate
        policies["map"] = planned("map", plug_in_policy(mdp, state_vector(constraints), penalty))
    threshold = constraint_probabilities(draws) > 0.5
    policies["mean_threshold"] = planned("mean_threshold", plug_in_policy(mdp, threshold, float(draws.penalty.mean())))
    if environment.true_constraints is not None and environment.true_penalty is not None:
        truth = plug_in_policy(mdp, environment.true_constraints, environment.true_penalty)
        policies["truth"] = planned("truth", truth)
    return policies


def _number(value, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def comparison_table(policies: dict[str, PlannedPolicy]) -> str:
    """A Markdown table of the policies: posterior and true return and violation probability.

    Returns and probabilities are means over the start states (a start drawn uniformly, as
    the demonstrations' are); ``+-`` is the Monte Carlo standard error.
    """
    lines = [
        "| policy | E[return \\| D] | P(violation \\| D) | true return | P(violation), truth | lambda |",
        "|---|---|---|---|---|---|",
    ]
    for policy in policies.values():
        metrics = policy.metrics
        name = METHODS[policy.method]
        if policy.method == "chance_constrained":
            name += f" (delta {policy.risk:g}{'' if policy.feasible else ', INFEASIBLE'})"
        mcse = float(np.sqrt(np.mean(np.square(metrics.violation_mcse))))
        true_return = None if metrics.true_return is None else float(metrics.true_return.mean())
        true_violation = None
        if metrics.true_violation_probability is not None:
            true_violation = float(metrics.true_violation_probability.mean())
        cells = [
            name,
            _number(float(metrics.expected_return.mean()), 2),
            f"{float(metrics.violation_probability.mean()):.3f}" + (f" +- {mcse:.3f}" if np.isfinite(mcse) else ""),
            _number(true_return, 2),
            _number(true_violation),
            _number(policy.lagrange_multiplier, 3) if policy.lagrange_multiplier is not None else "",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
