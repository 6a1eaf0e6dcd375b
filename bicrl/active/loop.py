"""The rounds of active learning (Algorithm 2): sample, query, answer, sample again.

Several independent experiments run in lockstep (:func:`active_learning_batch`), their
chains batched by :func:`bicrl.samplers.batch.grid_walk_batch_sampler`; every round pads
the data to the final length, so all rounds share one compilation.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bicrl.active.checks import check_shared_model, lockstep_settings, validate_truths
from bicrl.active.experts import Expert, checked_answer
from bicrl.active.information import information_scores
from bicrl.active.query import STRATEGIES, select_query_state
from bicrl.analysis.convert import samples_to_datatree
from bicrl.analysis.summary import classification_metrics, top_m_constraints
from bicrl.io.queries import QueryRecord
from bicrl.model.bicrl_model import CONSTRAINTS_SITE, PENALTY_SITE
from bicrl.model.demonstrations import Demonstrations
from bicrl.model.problem import Problem
from bicrl.samplers.batch import grid_walk_batch_sampler
from bicrl.samplers.run_settings import RunSettings, validate_count

__all__ = [
    "ActiveLearningResult",
    "RoundMetrics",
    "active_learning",
    "active_learning_batch",
    "final_posterior_datatree",
]


INFORMATION_DRAWS = 256
"""Evenly thinned draws of a round that score the queries of the ``"information"`` strategy."""


class RoundMetrics(NamedTuple):
    """One entry per round: round 0 is BICRL on the initial data, round ``q`` follows query ``q``.

    Attributes
    ----------
    round : ndarray, shape (R + 1,), int
    queried_state : ndarray, shape (R + 1,), int
        The state asked about before the round (-1 for round 0).
    n_pairs : ndarray, shape (R + 1,), int
        State-action pairs the round's posterior is conditioned on.
    map_tpr, map_fpr, map_fnr : ndarray, shape (R + 1,)
        Rates of the round's MAP estimate against the true constraints (NaN without them).
    top_m_tpr, top_m_fpr, top_m_fnr : ndarray, shape (R + 1,)
        Rates of the ``m`` states of largest posterior mean, ``m`` = the true count.
    variance_sum : ndarray, shape (R + 1,)
        ``sum_s p_s (1 - p_s)`` over all states.
    map_penalty, penalty_mean : ndarray, shape (R + 1,)
        The MAP's penalty and the posterior mean penalty.
    wall_time : ndarray, shape (R + 1,)
        Seconds the round took (query, expert and sampling; for the whole batch in
        :func:`active_learning_batch`; round 0 includes compilation).
    """

    round: np.ndarray
    queried_state: np.ndarray
    n_pairs: np.ndarray
    map_tpr: np.ndarray
    map_fpr: np.ndarray
    map_fnr: np.ndarray
    top_m_tpr: np.ndarray
    top_m_fpr: np.ndarray
    top_m_fnr: np.ndarray
    variance_sum: np.ndarray
    map_penalty: np.ndarray
    penalty_mean: np.ndarray
    wall_time: np.ndarray


class ActiveLearningResult(NamedTuple):
    """Output of one active-learning experiment.

    Attributes
    ----------
    metrics : RoundMetrics
    queries : QueryRecord
    demonstrations : Demonstrations
        The initial pairs followed by the queried ones; query round ``q``'s pairs carry the
        trajectory id ``max(initial ids) + q``.
    posterior_mean : ndarray, shape (R + 1, S)
        ``P(C_s = 1 | D)`` after each round.
    final_samples : dict
        The last round's draws: ``constraints`` (num_samples, S), ``penalty`` (num_samples,).
    final_log_joint, final_accept_prob : ndarray, shape (num_samples,)
    final_map : dict
        The last round's MAP estimate (site -> value).
    final_map_log_joint : float
    """

    metrics: RoundMetrics
    queries: QueryRecord
    demonstrations: Demonstrations
    posterior_mean: np.ndarray
    final_samples: dict
    final_log_joint: np.ndarray
    final_accept_prob: np.ndarray
    final_map: dict
    final_map_log_joint: float


def _append_pairs(demonstrations: Demonstrations, state: int, actions, trajectory: int) -> Demonstrations:
    n = len(actions)
    return Demonstrations(
        state=jnp.concatenate([demonstrations.state, jnp.full(n, state, jnp.int32)]),
        action=jnp.concatenate([demonstrations.action, jnp.asarray(actions, jnp.int32)]),
        trajectory=jnp.concatenate([demonstrations.trajectory, jnp.full(n, trajectory, jnp.int32)]),
    )


def _query_information(mdp, run, experiment: int, beta: float, pairs_per_query: int) -> np.ndarray:
    """The information of a query at each state under experiment ``experiment``'s draws of this round (thinned)."""
    constraints = np.asarray(run.samples[CONSTRAINTS_SITE][experiment])
    penalty = np.asarray(run.samples[PENALTY_SITE][experiment])
    keep = np.unique(np.linspace(0, constraints.shape[0] - 1, min(INFORMATION_DRAWS, constraints.shape[0])).astype(int))
    return information_scores(mdp, constraints[keep], penalty[keep], beta, pairs_per_query)


def _rates(predicted, truth) -> tuple[float, float, float]:
    if truth is None:
        return (np.nan, np.nan, np.nan)
    metrics = classification_metrics(predicted, truth)
    return metrics["tpr"], metrics["fpr"], metrics["fnr"]


def active_learning_batch(
    problems: Sequence[Problem],
    experts: Sequence[Expert],
    run_settings: Sequence[RunSettings],
    *,
    n_queries: int,
    pairs_per_query: int,
    strategy: str = STRATEGIES[0],
    true_constraints: Sequence | None = None,
    flip_ratio: float = 20.0,
    step_size: float = 1.0,
    init: str = "all_off",
    method: str = "map",
) -> list[ActiveLearningResult]:
    """Run independent active-learning experiments in lockstep (Algorithm 2).

    Experiment ``b`` is ``problems[b]`` (its initial data), ``experts[b]`` and
    ``run_settings[b]`` (its seed); all share one MDP, ``beta`` and priors, and one
    compiled sampler.

    Parameters
    ----------
    problems : sequence of Problem
        Each experiment's problem (:func:`~bicrl.model.problem.make_problem`; trusted, not
        validated again), with the MDP and model arguments of ``problems[0]``.
    experts : sequence of callable
        Each experiment's expert, ``expert(state, n, rng_key) -> n action ids``.
    run_settings : sequence of RunSettings
        Each experiment's seed; the same ``num_samples``, Grid-Walk steps per round (None:
        Grid Walk's default), one chain and no warm-up (``num_warmup`` None or 0) for all.
    n_queries : int
        ``M_Q``, queries per experiment (>= 0).
    pairs_per_query : int
        ``M_D``, pairs the expert gives per query (>= 1).
    strategy : {"information", "variance", "random"}
        Which state to ask (:func:`~bicrl.active.query.select_query_state`); default
        ``"information"``, scored on :data:`INFORMATION_DRAWS` evenly thinned draws of the
        round with ``pairs_per_query`` answers.
    true_constraints : sequence of array_like (S,), optional
        Each experiment's true constraints, for the metrics (NaN without them).
    flip_ratio, step_size, init, method
        As in :func:`bicrl.samplers.batch.grid_walk_batch_sampler` (``init`` applies to
        round 0; later rounds start from the previous MAP).

    Returns
    -------
    list of ActiveLearningResult
        One per experiment.

    Raises
    ------
    ValueError
        Naming the argument, before anything is compiled; ``"expert: ..."`` if an expert
        answers with something other than ``pairs_per_query`` valid action ids.
    """
    n_queries = validate_count(n_queries, "n_queries", 0)
    pairs_per_query = validate_count(pairs_per_query, "pairs_per_query", 1)
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    check_shared_model(problems)
    n_experiments = len(problems)
    experts = list(experts)
    if len(experts) != n_experiments or not all(callable(expert) for expert in experts):
        raise ValueError(f"experts must be {n_experiments} callables (state, n, rng_key) -> actions")
    num_samples, seeds = lockstep_settings(run_settings, n_experiments)
    mdp = problems[0].mdp
    truths = validate_truths(true_constraints, n_experiments, mdp.n_states)
    data = [problem.demonstrations for problem in problems]
    candidates = ~np.asarray(mdp.terminal)
    if not np.any(candidates):
        raise ValueError("mdp: every state is terminal, there is no state to query")
    sample = grid_walk_batch_sampler(
        mdp,
        num_samples=num_samples,
        **problems[0].model_kwargs(),
        flip_ratio=flip_ratio,
        step_size=step_size,
        init=init,
        method=method,
    )
    # One padded length for every round: all rounds reuse the first round's compilation.
    length = max(problem.n_pairs for problem in data) + n_queries * pairs_per_query
    round_keys = [jax.random.split(jax.random.key(seed), n_queries + 1) for seed in seeds]
    trajectory_base = [int(np.max(np.asarray(problem.trajectory))) for problem in data]

    rows = [[] for _ in range(n_experiments)]
    queried = [[] for _ in range(n_experiments)]
    means = [[] for _ in range(n_experiments)]
    init_params = None
    run = None
    for round_ in range(n_queries + 1):
        started = time.perf_counter()
        keys = [jax.random.split(round_keys[b][round_], 3) for b in range(n_experiments)]
        asked = [-1] * n_experiments
        if round_ > 0:
            counts = np.asarray(jnp.sum(run.samples[CONSTRAINTS_SITE], axis=1))
            for b in range(n_experiments):
                information = None
                if strategy == "information":
                    information = _query_information(mdp, run, b, problems[0].beta, pairs_per_query)
                state = select_query_state(counts[b], num_samples, candidates, strategy, keys[b][1], information)
                answer = checked_answer(
                    experts[b](state, pairs_per_query, keys[b][2]), pairs_per_query, mdp.n_actions, state
                )
                data[b] = _append_pairs(data[b], state, answer, trajectory_base[b] + round_)
                queried[b].append((np.full(pairs_per_query, round_), np.full(pairs_per_query, state), answer))
                asked[b] = state
        run = sample(jnp.stack([key[0] for key in keys]), data, init_params=init_params, length=length)
        # Algorithm 2: the next round starts from this round's MAP (constraints and penalty).
        init_params = run.map_estimate
        constraints = np.asarray(run.samples[CONSTRAINTS_SITE])
        penalty_mean = np.asarray(jnp.mean(run.samples[PENALTY_SITE], axis=1))
        map_constraints = np.asarray(run.map_estimate[CONSTRAINTS_SITE]).astype(bool)
        map_penalty = np.asarray(run.map_estimate[PENALTY_SITE])
        elapsed = time.perf_counter() - started
        for b in range(n_experiments):
            mean = constraints[b].mean(axis=0)
            means[b].append(mean)
            truth = truths[b]
            top = None if truth is None else top_m_constraints(mean, int(truth.sum()))
            rows[b].append(
                (
                    round_,
                    asked[b],
                    data[b].n_pairs,
                    *_rates(map_constraints[b], truth),
                    *_rates(top, truth),
                    float(np.sum(mean * (1.0 - mean))),
                    float(map_penalty[b]),
                    float(penalty_mean[b]),
                    elapsed,
                )
            )

    results = []
    for b in range(n_experiments):
        columns = list(zip(*rows[b], strict=True))
        metrics = RoundMetrics(
            *(np.asarray(column, dtype=np.int64) for column in columns[:3]),
            *(np.asarray(column, dtype=np.float64) for column in columns[3:]),
        )
        if queried[b]:
            record = QueryRecord(*(np.concatenate(part).astype(np.int64) for part in zip(*queried[b], strict=True)))
        else:
            record = QueryRecord(*(np.zeros(0, np.int64) for _ in range(3)))
        results.append(
            ActiveLearningResult(
                metrics=metrics,
                queries=record,
                demonstrations=data[b],
                posterior_mean=np.stack(means[b]),
                final_samples={name: np.asarray(value[b]) for name, value in run.samples.items()},
                final_log_joint=np.asarray(run.log_joint[b]),
                final_accept_prob=np.asarray(run.accept_prob[b]),
                final_map={name: np.asarray(value[b]) for name, value in run.map_estimate.items()},
                final_map_log_joint=float(run.map_log_joint[b]),
            )
        )
    return results


def active_learning(
    problem: Problem,
    expert: Expert,
    run_settings: RunSettings,
    *,
    n_queries: int,
    pairs_per_query: int,
    strategy: str = STRATEGIES[0],
    true_constraints=None,
    flip_ratio: float = 20.0,
    step_size: float = 1.0,
    init: str = "all_off",
) -> ActiveLearningResult:
    """Active constraint learning (paper, Algorithm 2) for one experiment.

    Parameters
    ----------
    problem : Problem
        The MDP, the initial data, ``beta`` and the priors (:func:`~bicrl.model.problem.make_problem`).
    expert : callable
        ``expert(state, n, rng_key) -> n action ids`` (see :func:`boltzmann_expert`).
    run_settings : RunSettings
        Grid-Walk steps per round (``num_samples``; None: Grid Walk's default) and the
        seed; one chain, no warm-up.
    n_queries, pairs_per_query, strategy
        ``M_Q``, ``M_D`` and ``"information"`` (default), ``"variance"`` or ``"random"``.
    true_constraints : array_like, shape (S,), optional
        For the metrics.
    flip_ratio, step_size, init
        As in :func:`active_learning_batch`.

    Returns
    -------
    ActiveLearningResult

    Raises
    ------
    ValueError
        As :func:`active_learning_batch`.

    Examples
    --------
    >>> env = paper_gridworld()  # doctest: +SKIP
    >>> expert = boltzmann_expert(env.mdp, env.true_constraints, env.true_penalty, beta=1.0)  # doctest: +SKIP
    >>> result = active_learning(make_problem(env.mdp, demos), expert, make_run_settings(seed=0),
    ...                          n_queries=10, pairs_per_query=10,
    ...                          true_constraints=env.true_constraints)  # doctest: +SKIP
    >>> result.metrics.map_tpr  # doctest: +SKIP
    """
    if not isinstance(problem, Problem):
        raise ValueError(f"problem must be a Problem (bicrl.model.make_problem), got {type(problem).__name__}")
    if not callable(expert):
        raise ValueError("expert must be a callable (state, n, rng_key) -> actions")
    (result,) = active_learning_batch(
        [problem],
        [expert],
        [run_settings],
        n_queries=n_queries,
        pairs_per_query=pairs_per_query,
        strategy=strategy,
        true_constraints=None if true_constraints is None else [true_constraints],
        flip_ratio=flip_ratio,
        step_size=step_size,
        init=init,
    )
    return result


def final_posterior_datatree(result: ActiveLearningResult, grid_shape=None, attrs: dict | None = None):
    """The last round's posterior as the DataTree of :mod:`bicrl.analysis.convert` (one chain).

    Groups ``posterior``, ``sample_stats`` (``lp``, ``acceptance_rate``) and ``map_estimate``,
    as ``bicrl infer`` writes them.
    """
    samples = {name: value[None] for name, value in result.final_samples.items()}
    sample_stats = {"lp": result.final_log_joint[None], "acceptance_rate": result.final_accept_prob[None]}
    map_estimate = {name: np.asarray(value)[None] for name, value in result.final_map.items()}
    map_estimate["lp"] = np.asarray([result.final_map_log_joint])
    return samples_to_datatree(samples, sample_stats, map_estimate, grid_shape, attrs)
