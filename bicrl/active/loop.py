"""The rounds of active learning (Algorithm 2): sample, query, answer, sample again.

Several independent experiments run side by side (:func:`active_learning_batch`), each
round sampled by :mod:`bicrl.active.rounds`: by default with the ``gibbs`` kernel, one
:func:`~bicrl.samplers.registry.run_sampler` call per experiment with all its chains; with
``sampler="gridwalk"`` (the paper's Figure 4) all experiments' chains in one Grid-Walk batch
(:func:`bicrl.samplers.batch.grid_walk_batch_sampler`). The samplers' ``init_params`` (one
start per chain) is the whole warm-start hook: no sampler code changed for it.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from bicrl.active.checks import check_shared_model, lockstep_settings, validate_stopping_rule, validate_truths
from bicrl.active.experts import Expert, checked_answer
from bicrl.active.information import information_scores
from bicrl.active.query import STRATEGIES, select_query_state
from bicrl.active.results import (
    STOP_REASONS,
    ActiveLearningResult,
    RoundMetrics,
    final_posterior_datatree,
    metrics_from_rows,
)
from bicrl.active.rounds import GRID_WALK, grid_walk_rounds, kernel_rounds, starting_draws
from bicrl.analysis.summary import classification_metrics, top_m_constraints
from bicrl.io.queries import QueryRecord
from bicrl.model.bicrl_model import CONSTRAINTS_SITE, PENALTY_SITE
from bicrl.model.demonstrations import Demonstrations
from bicrl.model.problem import Problem
from bicrl.samplers.registry import DEFAULT_KERNEL, KERNEL_NAMES, kernel_settings
from bicrl.samplers.run_settings import RunSettings, validate_count

# The result types live in bicrl.active.results; re-exported here, where they were first.
__all__ = [
    "STOP_REASONS",
    "ActiveLearningResult",
    "RoundMetrics",
    "active_learning",
    "active_learning_batch",
    "final_posterior_datatree",
]


INFORMATION_DRAWS = 256
"""Evenly thinned draws of a round (pooled over its chains) that score the queries of ``"information"``."""

WARM_START_WARMUP = 0
"""Warm-up sweeps of a round whose chains start from the previous round's draws (kernels other than ``gridwalk``).

Zero by default: ``gibbs`` anneals the first half of any warm-up from a likelihood
temperature of 1e-3, which undoes the warm start. Measured on the paper's grid (4 chains,
800 sweeps, seed 1): with 50 warm-up sweeps round 1 had a chain fall to penalty -0.2
(R-hat 1.78); with none the same round converged (R-hat 1.006) in less time.
"""


def _append_pairs(demonstrations: Demonstrations, state: int, actions, trajectory: int) -> Demonstrations:
    n = len(actions)
    return Demonstrations(
        state=jnp.concatenate([demonstrations.state, jnp.full(n, state, jnp.int32)]),
        action=jnp.concatenate([demonstrations.action, jnp.asarray(actions, jnp.int32)]),
        trajectory=jnp.concatenate([demonstrations.trajectory, jnp.full(n, trajectory, jnp.int32)]),
    )


def _query_information(mdp, samples: dict, beta: float, pairs_per_query: int) -> np.ndarray:
    """The information of a query at each state under one experiment's draws (chain, draw), pooled and thinned."""
    constraints = np.asarray(samples[CONSTRAINTS_SITE]).reshape(-1, mdp.n_states)
    penalty = np.asarray(samples[PENALTY_SITE]).reshape(-1)
    keep = np.unique(np.linspace(0, constraints.shape[0] - 1, min(INFORMATION_DRAWS, constraints.shape[0])).astype(int))
    return information_scores(mdp, constraints[keep], penalty[keep], beta, pairs_per_query)


def _rates(predicted, truth) -> tuple[float, float, float]:
    if truth is None:
        return (np.nan, np.nan, np.nan)
    metrics = classification_metrics(predicted, truth)
    return metrics["tpr"], metrics["fpr"], metrics["fnr"]


def _is_confident(mean, epsilon: float) -> bool:
    """Whether every state's posterior mean lies within ``epsilon`` of 0 or 1."""
    return bool(np.all((mean <= epsilon) | (mean >= 1.0 - epsilon)))


def active_learning_batch(
    problems: Sequence[Problem],
    experts: Sequence[Expert],
    run_settings: Sequence[RunSettings],
    *,
    n_queries: int,
    pairs_per_query: int,
    strategy: str = STRATEGIES[0],
    true_constraints: Sequence | None = None,
    min_information: float | None = None,
    until_confident: float | None = None,
    sampler: str = DEFAULT_KERNEL,
    warm_start_warmup: int | None = None,
    flip_ratio: float | None = None,
    step_size: float | None = None,
    init: str | None = None,
    method: str = "map",
) -> list[ActiveLearningResult]:
    """Run independent active-learning experiments side by side (Algorithm 2).

    Experiment ``b`` is ``problems[b]`` (its initial data), ``experts[b]`` and
    ``run_settings[b]`` (its seed); all share one MDP, ``beta`` and priors, and one
    sampler, which runs ``num_chains`` chains per experiment and round
    (:mod:`bicrl.active.rounds`).

    Round 0 starts every chain from the kernel's ``init`` (each from its own key). Each
    later round starts chain ``c`` from a draw of the previous round's chain ``c``, picked
    with the seed (:func:`~bicrl.active.rounds.starting_draws`), not from a single MAP, and
    every round is judged by the convergence verdict of ``bicrl infer``
    (:func:`bicrl.analysis.convergence.convergence`).

    Parameters
    ----------
    problems : sequence of Problem
        Each experiment's problem (:func:`~bicrl.model.problem.make_problem`; trusted, not
        validated again), with the MDP and model arguments of ``problems[0]``.
    experts : sequence of callable
        Each experiment's expert, ``expert(state, n, rng_key) -> n action ids``.
    run_settings : sequence of RunSettings
        Each experiment's seed; the same ``num_samples``, ``num_warmup`` and ``num_chains``
        for all. None draws or warm-up: the kernel's defaults in
        :data:`bicrl.samplers.registry.KERNELS` (``gibbs``: a warm-up and kept sweeps;
        ``gridwalk``: 4000 steps and no warm-up). The warm-up is round 0's; ``gridwalk`` takes
        none (``num_warmup`` None or 0). Several chains (``bicrl active`` runs 4) are what
        lets the verdict tell whether a round has converged.
    n_queries : int
        ``M_Q``, the most queries per experiment (>= 0).
    pairs_per_query : int
        ``M_D``, pairs the expert gives per query (>= 1).
    strategy : {"information", "variance", "random"}
        Which state to ask (:func:`~bicrl.active.query.select_query_state`); default
        ``"information"``, scored on :data:`INFORMATION_DRAWS` evenly thinned draws of the
        round with ``pairs_per_query`` answers.
    true_constraints : sequence of array_like (S,), optional
        Each experiment's true constraints, for the metrics (NaN without them).
    min_information : float, optional
        Stop an experiment, before asking, once the best query's information under the
        round's draws is below this many nats (scored as for ``"information"``, whatever
        the strategy).
    until_confident : float, optional
        Stop an experiment once every state's posterior mean lies within this distance of
        0 or 1 (in (0, 0.5)).
    sampler : str
        A kernel of :data:`bicrl.samplers.registry.KERNEL_NAMES`. Default
        :data:`~bicrl.samplers.registry.DEFAULT_KERNEL` (``"gibbs"``), the kernel whose rounds
        converge; ``"gridwalk"`` (the paper's) runs all experiments' chains in one batch, as
        the paper's Figure 4 does.
    warm_start_warmup : int, optional
        Warm-up of the rounds after round 0, whose chains start from the previous round's
        draws (>= 0; not for ``gridwalk``). Default :data:`WARM_START_WARMUP`.
    flip_ratio, step_size, init
        The kernel's settings of those names, where it has them (None: its defaults;
        ``init`` applies to round 0).
    method : {"map", "vmap"}
        ``gridwalk`` only: as in :func:`bicrl.samplers.batch.grid_walk_batch_sampler`.

    Returns
    -------
    list of ActiveLearningResult
        One per experiment; ``stop_reason`` and ``n_queries_asked`` say when each stopped.

    Raises
    ------
    ValueError
        Naming the argument, before anything is compiled; ``"expert: ..."`` if an expert
        answers with something other than ``pairs_per_query`` valid action ids.

    Notes
    -----
    Randomness: experiment ``b``'s seed gives ``n_queries + 1`` round keys; round ``r``'s
    key splits into the sampler's (split again, one per chain, for ``gridwalk``; the run's
    seed otherwise), the one that breaks ties or draws the random state, the expert's, and
    the one that picks the chains' starting draws. A stopped experiment is no longer
    sampled, except that with ``gridwalk`` its chains go on running with the others (one
    compiled shape); nothing of it is recorded.
    """
    n_queries = validate_count(n_queries, "n_queries", 0)
    pairs_per_query = validate_count(pairs_per_query, "pairs_per_query", 1)
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    if sampler not in KERNEL_NAMES:
        raise ValueError(f"sampler must be one of {', '.join(KERNEL_NAMES)}, got {sampler!r:.60}")
    settings = {
        name: value
        for name, value in (("flip_ratio", flip_ratio), ("step_size", step_size), ("init", init))
        if value is not None
    }
    if sampler == GRID_WALK:
        if warm_start_warmup is not None:
            raise ValueError("warm_start_warmup: gridwalk runs without warm-up (leave it None)")
        settings["method"] = method
    else:
        kernel_settings(sampler, **settings)  # names a setting the kernel does not have
        if method != "map":
            raise ValueError(f"method: applies to sampler gridwalk only, not {sampler}")
        warm_start_warmup = validate_count(
            WARM_START_WARMUP if warm_start_warmup is None else warm_start_warmup, "warm_start_warmup", 0
        )
    min_information, until_confident = validate_stopping_rule(min_information, until_confident)
    check_shared_model(problems)
    n_experiments = len(problems)
    experts = list(experts)
    if len(experts) != n_experiments or not all(callable(expert) for expert in experts):
        raise ValueError(f"experts must be {n_experiments} callables (state, n, rng_key) -> actions")
    num_samples, num_warmup, num_chains, seeds = lockstep_settings(run_settings, n_experiments, sampler)
    mdp = problems[0].mdp
    beta = problems[0].beta
    truths = validate_truths(true_constraints, n_experiments, mdp.n_states)
    data = [problem.demonstrations for problem in problems]
    candidates = ~np.asarray(mdp.terminal)
    if not np.any(candidates):
        raise ValueError("mdp: every state is terminal, there is no state to query")
    if sampler == GRID_WALK:
        # One padded length for every round: all rounds reuse the first round's compilation.
        length = max(problem.n_pairs for problem in data) + n_queries * pairs_per_query
        sample_round = grid_walk_rounds(
            mdp, problems[0].model_kwargs(), num_samples=num_samples, num_chains=num_chains, length=length, **settings
        )
    else:
        sample_round = kernel_rounds(
            sampler,
            problems[0],
            num_samples=num_samples,
            num_chains=num_chains,
            num_warmup=num_warmup,
            warm_start_warmup=warm_start_warmup,
            **settings,
        )
    round_keys = [jax.random.split(jax.random.key(seed), n_queries + 1) for seed in seeds]
    trajectory_base = [int(np.max(np.asarray(problem.trajectory))) for problem in data]
    scores_needed = strategy == "information" or min_information is not None

    rows = [[] for _ in range(n_experiments)]
    queried = [[] for _ in range(n_experiments)]
    means = [[] for _ in range(n_experiments)]
    verdicts = [[] for _ in range(n_experiments)]
    information = [None] * n_experiments  # each experiment's scores under its last round, for the next query
    stop_reasons = [None] * n_experiments  # None while the experiment goes on
    final = [None] * n_experiments  # each experiment's last recorded round (RoundDraws)
    previous = None  # each experiment's RoundDraws of the last round (None where it was not run)
    for round_ in range(n_queries + 1):
        started = time.perf_counter()
        # Per experiment: the sampler's, the query's, the expert's and the starting draws' key.
        keys = [jax.random.split(round_keys[b][round_], 4) for b in range(n_experiments)]
        asked = [-1] * n_experiments
        starts = None
        if round_ > 0:
            for b in range(n_experiments):
                if stop_reasons[b] is not None:
                    continue
                experiment_counts = np.asarray(previous[b].samples[CONSTRAINTS_SITE]).sum(axis=(0, 1))
                state = select_query_state(
                    experiment_counts, num_chains * num_samples, candidates, strategy, keys[b][1], information[b]
                )
                answer = checked_answer(
                    experts[b](state, pairs_per_query, keys[b][2]), pairs_per_query, mdp.n_actions, state
                )
                data[b] = _append_pairs(data[b], state, answer, trajectory_base[b] + round_)
                queried[b].append((np.full(pairs_per_query, round_), np.full(pairs_per_query, state), answer))
                asked[b] = state
            starts = [
                None if draws is None else starting_draws(draws.samples, keys[b][3]) for b, draws in enumerate(previous)
            ]
        judged = [reason is None for reason in stop_reasons]
        previous = sample_round([key[0] for key in keys], data, starts, judged)
        for b in range(n_experiments):
            if stop_reasons[b] is not None:
                continue
            draws = previous[b]
            samples = draws.samples
            best_chain = int(np.argmax(draws.map_log_joint))
            map_estimate = {name: value[best_chain] for name, value in draws.map_estimate.items()}
            final[b] = draws
            verdict = draws.verdict
            verdicts[b].append(verdict)
            mean = samples[CONSTRAINTS_SITE].mean(axis=(0, 1))
            means[b].append(mean)
            best_information = np.nan
            if until_confident is not None and _is_confident(mean, until_confident):
                stop_reasons[b] = "until_confident"
            elif scores_needed and round_ < n_queries:
                information[b] = _query_information(mdp, samples, beta, pairs_per_query)
                best_information = float(np.max(information[b][candidates]))
                if min_information is not None and best_information < min_information:
                    stop_reasons[b] = "min_information"
            truth = truths[b]
            top = None if truth is None else top_m_constraints(mean, int(truth.sum()))
            rows[b].append(
                (
                    round_,
                    asked[b],
                    data[b].n_pairs,
                    *_rates(map_estimate[CONSTRAINTS_SITE].astype(bool), truth),
                    *_rates(top, truth),
                    float(np.sum(mean * (1.0 - mean))),
                    float(map_estimate[PENALTY_SITE]),
                    float(samples[PENALTY_SITE].mean()),
                    best_information,
                    verdict.converged,
                    verdict.max_rhat,
                    verdict.min_ess_bulk,
                    verdict.min_ess_tail,
                )
            )
        elapsed = time.perf_counter() - started
        for b in range(n_experiments):
            if len(rows[b]) == round_ + 1:  # recorded this round
                rows[b][-1] = (*rows[b][-1], elapsed)
        if all(reason is not None for reason in stop_reasons):
            break

    results = []
    for b in range(n_experiments):
        metrics = metrics_from_rows(rows[b])
        if queried[b]:
            record = QueryRecord(*(np.concatenate(part).astype(np.int64) for part in zip(*queried[b], strict=True)))
        else:
            record = QueryRecord(*(np.zeros(0, np.int64) for _ in range(3)))
        draws = final[b]
        results.append(
            ActiveLearningResult(
                metrics=metrics,
                queries=record,
                demonstrations=data[b],
                posterior_mean=np.stack(means[b]),
                convergence=tuple(verdicts[b]),
                stop_reason=stop_reasons[b] or "budget",
                final_samples=draws.samples,
                final_log_joint=draws.log_joint,
                final_accept_prob=draws.accept_prob,
                final_map=draws.map_estimate,
                final_map_log_joint=draws.map_log_joint,
                final_conditional_probability=draws.conditional_probability,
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
    min_information: float | None = None,
    until_confident: float | None = None,
    sampler: str = DEFAULT_KERNEL,
    warm_start_warmup: int | None = None,
    flip_ratio: float | None = None,
    step_size: float | None = None,
    init: str | None = None,
) -> ActiveLearningResult:
    """Active constraint learning (paper, Algorithm 2) for one experiment.

    Parameters
    ----------
    problem : Problem
        The MDP, the initial data, ``beta`` and the priors (:func:`~bicrl.model.problem.make_problem`).
    expert : callable
        ``expert(state, n, rng_key) -> n action ids`` (see :func:`boltzmann_expert`).
    run_settings : RunSettings
        Kept draws per round and chain, round 0's warm-up (None: the kernel's defaults;
        ``gridwalk`` takes none), chains (``bicrl active`` runs 4) and the seed.
    n_queries, pairs_per_query, strategy
        ``M_Q`` (the most queries), ``M_D`` and ``"information"`` (default), ``"variance"``
        or ``"random"``.
    true_constraints : array_like, shape (S,), optional
        For the metrics.
    min_information, until_confident : float, optional
        The stopping rule (see :func:`active_learning_batch`): ``result.n_queries_asked``
        and ``result.stop_reason`` say when and why it stopped.
    sampler, warm_start_warmup, flip_ratio, step_size, init
        As in :func:`active_learning_batch`: default the ``gibbs`` kernel.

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
    >>> result = active_learning(make_problem(env.mdp, demos), expert, make_run_settings(num_chains=4, seed=0),
    ...                          n_queries=10, pairs_per_query=10, until_confident=0.05,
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
        min_information=min_information,
        until_confident=until_confident,
        sampler=sampler,
        warm_start_warmup=warm_start_warmup,
        flip_ratio=flip_ratio,
        step_size=step_size,
        init=init,
    )
    return result
