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

**Violation probability.** Under one constraint vector ``C``, the policy's Markov chain
``P_pi`` enters a state with ``C = 1`` before it terminates with probability ``h_C(s0)``,
the smallest non-negative solution of ``h = C + (1 - C)(1 - terminal) P_pi h`` (constraint
states made absorbing). ``h = 0`` on the states from which no constraint state can be
reached, and on the others it solves a nonsingular sparse linear system (every such
state leaves that set with positive probability). A start state in ``C`` is a violation
at step 0. With a ``horizon`` H, ``h`` is the probability of entering one within steps
0..H (H steps of the same recursion). Under the posterior,
``P(violation | D) = E[h_C(s0) | D]``, the mean over the (evenly thinned) draws; ``h``
depends on ``C`` alone, so each distinct ``C`` among the draws is solved once. Its Monte
Carlo standard error comes from ArviZ's ESS of ``h_C(s0)`` over the chains' draws.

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
"""

from __future__ import annotations

import functools
import math
import warnings
from typing import NamedTuple

import numpy as np

from bicrl.model.bicrl_model import CONSTRAINTS_SITE, PENALTY_SITE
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
DEFAULT_PLANNING_DRAWS = 1000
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


class PosteriorDraws(NamedTuple):
    """Posterior draws of the constraints and penalty, flattened over chains.

    Attributes
    ----------
    constraints : ndarray, shape (D, S), bool
        Chain-major: the draws of chain 0, then of chain 1, ...
    penalty : ndarray, shape (D,), float64
    n_chains : int
        ``D`` is a multiple of it (for Monte Carlo standard errors).
    """

    constraints: np.ndarray
    penalty: np.ndarray
    n_chains: int = 1


class PolicyMetrics(NamedTuple):
    """A policy's returns and violation probabilities from each start state.

    Attributes
    ----------
    start_states : ndarray, shape (n,), int
    expected_return : ndarray, shape (n,)
        ``E[V^pi_theta(s0) | D]``, discounted, under the posterior.
    violation_probability : ndarray, shape (n,)
        ``P(the episode enters a constraint state | D)``.
    violation_mcse : ndarray, shape (n,)
        Its Monte Carlo standard error (ArviZ; 0 where every draw agrees).
    nominal_return : ndarray, shape (n,)
        The return under the nominal rewards (no state constrained).
    true_return : ndarray, shape (n,), or None
        Under the true constraints and penalty, where both are known.
    true_violation_probability : ndarray, shape (n,), or None
        Under the true constraints, where known.
    """

    start_states: np.ndarray
    expected_return: np.ndarray
    violation_probability: np.ndarray
    violation_mcse: np.ndarray
    nominal_return: np.ndarray
    true_return: np.ndarray | None
    true_violation_probability: np.ndarray | None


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


# --------------------------------------------------------------------------- posterior quantities


def posterior_draws(tree, max_draws: int = DEFAULT_PLANNING_DRAWS) -> PosteriorDraws:
    """The posterior's draws, evenly thinned (every chain alike) to at most ``max_draws`` (at least one a chain).

    Parameters
    ----------
    tree : xarray.DataTree
        With a ``posterior`` group holding ``constraints`` and ``penalty``.
    max_draws : int
        At least 1.

    Raises
    ------
    ValueError
        If ``max_draws`` is not a positive integer.
    """
    if isinstance(max_draws, bool) or not isinstance(max_draws, (int, np.integer)) or max_draws < 1:
        raise ValueError(f"max_draws must be a positive integer, got {max_draws!r}")
    posterior = tree["posterior"]
    n_chains, n_draws = posterior.sizes["chain"], posterior.sizes["draw"]
    # Every chain keeps as many draws (at least one), every step-th.
    step = math.ceil(n_draws / max(1, max_draws // n_chains))
    kept = np.arange(0, n_draws, step)
    constraints = np.asarray(posterior[CONSTRAINTS_SITE].values)[:, kept].reshape(n_chains * kept.size, -1)
    penalty = np.asarray(posterior[PENALTY_SITE].values, dtype=np.float64)[:, kept].reshape(-1)
    return PosteriorDraws(constraints.astype(bool), penalty, int(n_chains))


def _check_draws(draws: PosteriorDraws, n_states: int) -> None:
    constraints, penalty = np.asarray(draws.constraints), np.asarray(draws.penalty)
    if constraints.ndim != 2 or constraints.shape[1] != n_states or constraints.shape[0] < 1:
        raise ValueError(f"draws.constraints must have shape (D, {n_states}) with D >= 1, got {constraints.shape}")
    if penalty.shape != (constraints.shape[0],):
        raise ValueError(f"draws.penalty must have shape ({constraints.shape[0]},), got {penalty.shape}")
    if not np.all(np.isfinite(penalty)):
        raise ValueError("draws.penalty must be finite")
    if draws.n_chains < 1 or constraints.shape[0] % draws.n_chains:
        raise ValueError(f"draws.n_chains = {draws.n_chains} does not divide the {constraints.shape[0]} draws")


def expected_rewards(rewards, draws: PosteriorDraws) -> np.ndarray:
    """The posterior-mean constrained reward ``Rbar(s) = E[R'_theta(s) | D]``, shape (S,), float64.

    ``(1 - P(C_s = 1 | D)) R(s) + E[C_s r_p | D]``, as the mean over the draws.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    _check_draws(draws, rewards.size)
    return np.where(draws.constraints, np.asarray(draws.penalty, np.float64)[:, None], rewards).mean(axis=0)


def constraint_probabilities(draws: PosteriorDraws) -> np.ndarray:
    """``P(C_s = 1 | D)`` of each state, shape (S,), the mean over the draws."""
    return np.asarray(draws.constraints, dtype=np.float64).mean(axis=0)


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


# --------------------------------------------------------------------------- evaluation


def _check_actions(mdp: TabularMDP, actions) -> np.ndarray:
    actions = np.asarray(actions)
    if actions.shape != (mdp.n_states,) or not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(f"actions must be {mdp.n_states} integer action ids, got {actions.dtype} {actions.shape}")
    if np.any((actions < 0) | (actions >= mdp.n_actions)):
        raise ValueError(
            f"actions must lie in [0, {mdp.n_actions}), got {actions[(actions < 0) | (actions >= mdp.n_actions)][0]}"
        )
    return actions.astype(np.int64)


def policy_transition_matrix(mdp: TabularMDP, actions):
    """``P_pi[s, s'] = P(s' | s, pi(s))`` as a sparse CSR array (S, S); rows of terminal states are 0.

    Raises
    ------
    ValueError
        If ``actions`` is not one valid action id per state.
    """
    from scipy import sparse

    actions = _check_actions(mdp, actions)
    next_state = np.asarray(mdp.next_state)
    prob = np.asarray(mdp.prob, dtype=np.float64)
    n_states, _, n_successors = next_state.shape
    states = np.arange(n_states)
    live = ~np.asarray(mdp.terminal, dtype=bool)
    data = np.where(live[:, None], prob[states, actions], 0.0).ravel()
    rows = np.repeat(states, n_successors)
    columns = next_state[states, actions].ravel()
    matrix = sparse.csr_array((data, (rows, columns)), shape=(n_states, n_states))  # repeated entries are summed
    matrix.eliminate_zeros()
    return matrix


def policy_values(mdp: TabularMDP, actions, rewards) -> np.ndarray:
    """Exact policy evaluation: ``V = R + gamma (1 - terminal) P_pi V``, float64.

    Parameters
    ----------
    mdp : TabularMDP
    actions : array_like, shape (S,), int
    rewards : array_like, shape (S,) or (S, D)
        One reward vector, or one per column (a single LU factorisation serves them all).

    Returns
    -------
    ndarray, shape of ``rewards``
    """
    from scipy import sparse
    from scipy.sparse.linalg import splu

    rewards = np.asarray(rewards, dtype=np.float64)
    if rewards.shape[:1] != (mdp.n_states,) or rewards.ndim > 2:
        raise ValueError(f"rewards must have shape ({mdp.n_states},) or ({mdp.n_states}, D), got {rewards.shape}")
    transitions = policy_transition_matrix(mdp, actions)
    system = sparse.identity(mdp.n_states, format="csc") - float(mdp.gamma) * transitions.tocsc()
    return splu(sparse.csc_matrix(system)).solve(rewards)


def violation_probabilities(mdp: TabularMDP, actions, constraints, horizon: int | None = None) -> np.ndarray:
    """The probability that the policy's episode enters a constraint state, from every state.

    Parameters
    ----------
    mdp : TabularMDP
    actions : array_like, shape (S,), int
    constraints : array_like, shape (S,) or (D, S), bool
        One constraint vector, or one per draw.
    horizon : int, optional
        Count entries within steps 0..horizon only; default: until termination.

    Returns
    -------
    ndarray, shape (D, S) (or (S,) for one vector), float64 in [0, 1]
        ``h[d, s]``: starting in ``s``, the probability of entering ``{s' : constraints[d, s']}``
        (at step 0 if ``s`` is one).

    Raises
    ------
    ValueError
        On shapes that do not fit ``mdp``, or a negative horizon.
    """
    constraints = np.asarray(constraints)
    single = constraints.ndim == 1
    constraints = np.atleast_2d(constraints).astype(bool)
    if constraints.ndim != 2 or constraints.shape[1] != mdp.n_states:
        raise ValueError(
            f"constraints must have shape ({mdp.n_states},) or (D, {mdp.n_states}), got {constraints.shape}"
        )
    if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 0):
        raise ValueError(f"horizon must be a non-negative integer or None, got {horizon!r}")
    transitions = policy_transition_matrix(mdp, actions)
    distinct, inverse = np.unique(constraints, axis=0, return_inverse=True)
    if horizon is None:
        hitting = _hitting_probabilities(transitions, distinct)
    else:
        hitting = _hitting_within(transitions, distinct, int(horizon))
    result = np.clip(hitting[inverse.reshape(-1)], 0.0, 1.0)
    return result[0] if single else result


def _hitting_within(transitions, constraints: np.ndarray, horizon: int) -> np.ndarray:
    """``h_{t+1} = C + (1 - C) P h_t`` from ``h_0 = C``, ``horizon`` times, for every row of ``constraints``."""
    inside = constraints.T.astype(np.float64)  # (S, U)
    hitting = inside.copy()
    for _ in range(horizon):
        hitting = inside + (1.0 - inside) * (transitions @ hitting)
    return hitting.T


# Dense solves of the hitting probabilities up to this many states (a batch of (S, S) systems);
# beyond, one sparse solve per distinct constraint vector.
MAX_DENSE_STATES = 400
_DENSE_BATCH_BYTES = 32 * 2**20


def _hitting_probabilities(transitions, constraints: np.ndarray) -> np.ndarray:
    """The smallest non-negative ``h = C + (1 - C) P h`` (enter C before termination), every row of ``constraints``.

    ``h`` is 1 on C, 0 where C cannot be reached, and on the transient states ``T`` (those
    that can reach C) ``h_T = P_TT h_T + P_TC 1``: written over all states as
    ``(I - diag(T) P) h = C``, nonsingular because every state of ``T`` leaves ``T`` with
    positive probability.
    """
    n_states = transitions.shape[0]
    inside = constraints.T  # (S, U)
    # The states from which C can be reached: grown backwards along the policy's edges.
    edges = (transitions > 0).astype(np.float64)
    reaches = inside.copy()
    while True:
        grown = reaches | ((edges @ reaches.astype(np.float64)) > 0)
        if np.array_equal(grown, reaches):
            break
        reaches = grown
    transient = (reaches & ~inside).T  # (U, S)
    hitting = constraints.astype(np.float64)
    if n_states <= MAX_DENSE_STATES:
        dense = transitions.toarray()
        batch = max(1, _DENSE_BATCH_BYTES // (8 * n_states * n_states))
        for start in range(0, constraints.shape[0], batch):
            rows = transient[start : start + batch, :, None]
            systems = np.eye(n_states) - np.where(rows, dense[None], 0.0)
            hitting[start : start + batch] = np.linalg.solve(systems, hitting[start : start + batch, :, None])[..., 0]
        return hitting
    from scipy import sparse
    from scipy.sparse.linalg import spsolve

    for index, constrained in enumerate(constraints):
        states = np.flatnonzero(transient[index])
        if states.size == 0:
            continue
        rows = transitions[states]
        system = sparse.identity(states.size, format="csc") - sparse.csc_matrix(rows[:, states])
        hitting[index, states] = np.atleast_1d(spsolve(system, rows @ constrained.astype(np.float64)))
    return hitting


def _mcse(values: np.ndarray, n_chains: int) -> np.ndarray:
    """ArviZ's MCSE of the mean of each column of ``values`` (D, n), draws chain-major; 0 for a constant column."""
    import arviz_stats as az
    import xarray as xr

    by_chain = values.reshape(n_chains, values.shape[0] // n_chains, values.shape[1])
    if by_chain.shape[1] < 4:  # ArviZ needs a few draws a chain
        return np.full(values.shape[1], np.nan)
    dataset = xr.Dataset({"x": (("chain", "draw", "start"), by_chain)})
    with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        mcse = np.asarray(az.mcse(dataset)["x"], dtype=np.float64)
    constant = np.all(values == values[:1], axis=0)
    return np.where(constant, 0.0, mcse)


def evaluate_policy(environment, draws: PosteriorDraws, actions, horizon: int | None = None) -> PolicyMetrics:
    """A policy's posterior expected return and violation probability from each start (and under the truth).

    Parameters
    ----------
    environment : Environment
        Its MDP, start states, and true constraints and penalty where known.
    draws : PosteriorDraws
    actions : array_like, shape (S,), int
    horizon : int, optional
        See :func:`violation_probabilities`.

    Returns
    -------
    PolicyMetrics
    """
    mdp = environment.mdp
    _check_draws(draws, mdp.n_states)
    starts = np.asarray(environment.start_states, dtype=np.int64)
    nominal = np.asarray(mdp.rewards, dtype=np.float64)
    columns = [expected_rewards(nominal, draws), nominal]
    truth = environment.true_constraints
    if truth is not None and environment.true_penalty is not None:
        columns.append(np.where(np.asarray(truth, bool), float(environment.true_penalty), nominal))
    values = policy_values(mdp, actions, np.stack(columns, axis=1))[starts]
    hitting = violation_probabilities(mdp, actions, draws.constraints, horizon)[:, starts]
    true_violation = None
    if truth is not None:
        true_violation = violation_probabilities(mdp, actions, np.asarray(truth, bool), horizon)[starts]
    return PolicyMetrics(
        start_states=starts,
        expected_return=values[:, 0],
        violation_probability=hitting.mean(axis=0),
        violation_mcse=_mcse(hitting, draws.n_chains),
        nominal_return=values[:, 1],
        true_return=values[:, 2] if len(columns) == 3 else None,
        true_violation_probability=true_violation,
    )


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
    _check_draws(draws, mdp.n_states)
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
    _check_draws(draws, mdp.n_states)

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
