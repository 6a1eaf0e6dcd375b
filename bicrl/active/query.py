"""The query step of active learning (Algorithm 2): which state to ask the expert about."""

from __future__ import annotations

import numpy as np

__all__ = ["STRATEGIES", "select_query_state"]

STRATEGIES = ("information", "variance", "random")
"""``information`` first: the default (:mod:`bicrl.active.information`)."""


def select_query_state(constraint_counts, n_draws: int, candidates, strategy: str, rng_key, information=None) -> int:
    """The state to ask the expert about (Algorithm 2's query step).

    Parameters
    ----------
    constraint_counts : array_like, shape (S,), int
        Draws in which each state's constraint bit is on.
    n_draws : int
        Number of draws.
    candidates : array_like, shape (S,), bool
        States that may be queried (the non-terminal ones).
    strategy : {"information", "variance", "random"}
        ``"information"``: the largest ``information`` score; ``"variance"``: the largest
        posterior variance ``p (1 - p)``, compared exactly as the integer ``k (n - k)``;
        ties drawn uniformly with ``rng_key``; ``"random"``: uniform.
    rng_key : jax.random key
    information : array_like, shape (S,), optional
        With ``"information"``: each state's score
        (:func:`~bicrl.active.information.information_scores`).

    Returns
    -------
    int
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    counts = np.asarray(constraint_counts, dtype=np.int64)
    candidates = np.asarray(candidates, dtype=bool)
    if candidates.shape != counts.shape or not np.any(candidates):
        raise ValueError(f"candidates must be a boolean mask of shape {counts.shape} with at least one state")
    if np.any((counts < 0) | (counts > n_draws)):
        raise ValueError(f"constraint_counts must lie in [0, n_draws = {n_draws}]")
    pool = np.flatnonzero(candidates)
    if strategy == "information":
        if information is None:
            raise ValueError('strategy "information" needs the information scores')
        information = np.asarray(information, dtype=np.float64)
        if information.shape != counts.shape or not np.all(np.isfinite(information[pool])):
            raise ValueError(f"information must hold a finite score for every candidate, shape {counts.shape}")
        score = information[pool]
        pool = pool[score == score.max()]
    elif strategy == "variance":
        score = counts[pool] * (n_draws - counts[pool])
        pool = pool[score == score.max()]
    import jax  # here, not at the top: the command line reads STRATEGIES without JAX

    return int(pool[int(jax.random.randint(rng_key, (), 0, pool.size))])
