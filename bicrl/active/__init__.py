"""Active constraint learning (paper, Section 2.4, Algorithm 2).

Each round runs BICRL (Grid Walk), then asks the expert about the state whose constraint
bit the posterior is least sure of: the largest posterior variance ``p (1 - p)`` with
``p = P(C_s = 1 | D)`` (strategy ``"variance"``), or a uniformly drawn state (``"random"``,
the naive baseline); only non-terminal states are asked about. The expert answers with
``M_D`` actions at that state, the pairs join the data, and BICRL runs again, started
from the previous round's MAP estimate (constraints and penalty): the warm start is part
of the algorithm.

The expert is any callable ``expert(state, n, rng_key) -> actions`` (``n`` action ids);
:func:`boltzmann_expert` simulates one from known constraints, :func:`replay_expert`
answers from a recorded run. Several independent experiments run in lockstep
(:func:`active_learning_batch`), their chains batched by
:func:`bicrl.samplers.batch.grid_walk_batch_sampler`; every round pads the data to the
final length, so all rounds share one compilation.

Randomness: experiment ``b``'s seed (``run_settings[b].seed``) gives ``n_queries + 1``
round keys, each split into the sampler's key, the key that breaks ties or draws the
random state, and the expert's key.

Modules: :mod:`~bicrl.active.experts` (who answers), :mod:`~bicrl.active.query` (which
state is asked), :mod:`~bicrl.active.loop` (the rounds), :mod:`~bicrl.active.checks` (its
arguments). It drives a sampler, so it lives above :mod:`bicrl.samplers`, not in
:mod:`bicrl.analysis`.
"""

from bicrl.active.experts import Expert, QueryRecord, boltzmann_expert, replay_expert
from bicrl.active.loop import (
    ActiveLearningResult,
    RoundMetrics,
    active_learning,
    active_learning_batch,
    final_posterior_datatree,
)
from bicrl.active.query import STRATEGIES, select_query_state

__all__ = [
    "STRATEGIES",
    "ActiveLearningResult",
    "Expert",
    "QueryRecord",
    "RoundMetrics",
    "active_learning",
    "active_learning_batch",
    "boltzmann_expert",
    "final_posterior_datatree",
    "replay_expert",
    "select_query_state",
]
