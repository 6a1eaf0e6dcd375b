"""What active learning returns (:func:`bicrl.active.active_learning`): per-round metrics and the last posterior."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bicrl.analysis.convert import samples_to_datatree
from bicrl.io.queries import QueryRecord
from bicrl.model.demonstrations import Demonstrations

__all__ = ["STOP_REASONS", "ActiveLearningResult", "RoundMetrics", "final_posterior_datatree", "metrics_from_rows"]

STOP_REASONS = ("budget", "until_confident", "min_information")
"""Why an experiment stopped: it asked ``n_queries``; every posterior mean came within
``until_confident`` of 0 or 1; or the best query's information fell below ``min_information``."""


class RoundMetrics(NamedTuple):
    """One entry per round: round 0 is BICRL on the initial data, round ``q`` follows query ``q``.

    ``R`` is the number of queries the experiment asked (``n_queries``, or fewer where a
    stopping rule ended it).

    Attributes
    ----------
    round : ndarray, shape (R + 1,), int
    queried_state : ndarray, shape (R + 1,), int
        The state asked about before the round (-1 for round 0).
    n_pairs : ndarray, shape (R + 1,), int
        State-action pairs the round's posterior is conditioned on.
    map_tpr, map_fpr, map_fnr : ndarray, shape (R + 1,)
        Rates of the round's MAP estimate (the best state any chain visited) against the
        true constraints (NaN without them).
    top_m_tpr, top_m_fpr, top_m_fnr : ndarray, shape (R + 1,)
        Rates of the ``m`` states of largest posterior mean, ``m`` = the true count.
    variance_sum : ndarray, shape (R + 1,)
        ``sum_s p_s (1 - p_s)`` over all states.
    map_penalty, penalty_mean : ndarray, shape (R + 1,)
        The MAP's penalty and the posterior mean penalty.
    best_information : ndarray, shape (R + 1,)
        Nats of information of the best query under the round's draws, what the next query
        would score; NaN where it was not computed (the last round, or strategies other
        than ``"information"`` without ``min_information``).
    converged : ndarray, shape (R + 1,), bool
        The round's convergence verdict (:func:`bicrl.analysis.convergence.convergence`,
        the verdict of ``bicrl infer``) over its chains.
    max_rhat, min_ess_bulk, min_ess_tail : ndarray, shape (R + 1,)
        The verdict's worst split R-hat and smallest bulk and tail ESS.
    wall_time : ndarray, shape (R + 1,)
        Seconds the round took (query, expert, sampling and verdict; for the whole batch in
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
    best_information: np.ndarray
    converged: np.ndarray
    max_rhat: np.ndarray
    min_ess_bulk: np.ndarray
    min_ess_tail: np.ndarray
    wall_time: np.ndarray


_METRIC_DTYPES = {"round": np.int64, "queried_state": np.int64, "n_pairs": np.int64, "converged": bool}
"""The columns of :class:`RoundMetrics` that are not float64."""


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
        ``P(C_s = 1 | D)`` after each round (over all its chains).
    convergence : tuple of Convergence
        Each round's full verdict (cause and remedy included), ``R + 1`` of them.
    stop_reason : str
        One of :data:`STOP_REASONS`.
    final_samples : dict
        The last round's draws: ``constraints`` (num_chains, num_samples, S), ``penalty``
        (num_chains, num_samples).
    final_log_joint, final_accept_prob : ndarray, shape (num_chains, num_samples)
    final_map : dict
        The last round's MAP estimate of each chain (site -> value, leading dim num_chains),
        as ``bicrl infer``'s ``map_estimate`` group; the metrics use the best of them.
    final_map_log_joint : ndarray, shape (num_chains,)
    final_conditional_probability : ndarray, shape (num_chains, num_samples, S), or None
        The last round's ``P(C_k = 1 | rest)`` at each draw, for a kernel that records it
        (``gibbs``): what the verdict judges a bit by that never flips.
    """

    metrics: RoundMetrics
    queries: QueryRecord
    demonstrations: Demonstrations
    posterior_mean: np.ndarray
    convergence: tuple
    stop_reason: str
    final_samples: dict
    final_log_joint: np.ndarray
    final_accept_prob: np.ndarray
    final_map: dict
    final_map_log_joint: np.ndarray
    final_conditional_probability: np.ndarray | None = None

    @property
    def n_queries_asked(self) -> int:
        """Queries the experiment asked: ``n_queries`` unless a stopping rule ended it sooner."""
        return int(self.metrics.round.size - 1)


def metrics_from_rows(rows) -> RoundMetrics:
    """:class:`RoundMetrics` from one tuple of its fields per round, each column as its dtype."""
    columns = list(zip(*rows, strict=True))
    return RoundMetrics(
        *(
            np.asarray(column, dtype=_METRIC_DTYPES.get(name, np.float64))
            for name, column in zip(RoundMetrics._fields, columns, strict=True)
        )
    )


def final_posterior_datatree(result: ActiveLearningResult, grid_shape=None, attrs: dict | None = None):
    """The last round's posterior as the DataTree of :mod:`bicrl.analysis.convert`, all its chains.

    Groups ``posterior``, ``sample_stats`` (``lp``, ``acceptance_rate``, and
    ``conditional_probability`` where the kernel recorded it) and ``map_estimate`` (one per
    chain), as ``bicrl infer`` writes them.
    """
    sample_stats = {"lp": result.final_log_joint, "acceptance_rate": result.final_accept_prob}
    if result.final_conditional_probability is not None:
        sample_stats["conditional_probability"] = result.final_conditional_probability
    map_estimate = {name: np.asarray(value) for name, value in result.final_map.items()}
    map_estimate["lp"] = np.asarray(result.final_map_log_joint)
    return samples_to_datatree(result.final_samples, sample_stats, map_estimate, grid_shape, attrs)
