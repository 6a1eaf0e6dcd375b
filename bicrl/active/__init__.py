"""Active constraint learning (paper, Section 2.4, Algorithm 2).

Each round runs BICRL (by default the ``gibbs`` kernel; any kernel of
:mod:`bicrl.samplers.registry` by name, ``"gridwalk"`` for the paper's), then asks the
expert about a state: by default the one whose answers carry the most information about
the constraints and the penalty under the current posterior (strategy ``"information"``,
:mod:`~bicrl.active.information`); the paper's rule, the state whose bit the posterior is
least sure of, the largest posterior variance ``p (1 - p)`` with ``p = P(C_s = 1 | D)``
(``"variance"``); or a uniformly drawn state (``"random"``, the naive baseline). Only
non-terminal states are asked about. The expert answers with ``M_D`` actions at that
state, the pairs join the data, and BICRL runs again. Each round runs several chains;
after round 0 each chain starts from a draw of its own chain of the previous round (not
from one MAP estimate, which would make the chains agree by construction), and each round
gets the convergence verdict of ``bicrl infer``
(:func:`bicrl.analysis.convergence.convergence`). A stopping rule may end the queries
early: when the best query's information falls below ``min_information`` nats, or when
every state's posterior mean is within ``until_confident`` of 0 or 1.

The expert is any callable ``expert(state, n, rng_key) -> actions`` (``n`` action ids);
:func:`boltzmann_expert` simulates one from known constraints, :func:`replay_expert`
answers from a recorded run, :func:`answer_file_expert` reads a person's answers from a CSV
file (and with ``ask=True`` asks for them and waits). Several independent experiments run side by side
(:func:`active_learning_batch`): with ``gibbs`` one
:func:`~bicrl.samplers.registry.run_sampler` call per experiment and round; with
``gridwalk`` all their chains in one batch of
:func:`bicrl.samplers.batch.grid_walk_batch_sampler` (:mod:`~bicrl.active.rounds`).

Randomness: experiment ``b``'s seed (``run_settings[b].seed``) gives ``n_queries + 1``
round keys, each split into the sampler's key (one per chain for ``gridwalk``, the run's
seed otherwise), the key that breaks ties or draws the random state, the expert's key and
the key that picks the chains' starting draws.

Modules: :mod:`~bicrl.active.experts` (who answers), :mod:`~bicrl.active.answer_file` (a
person, through a file), :mod:`~bicrl.active.query` (which state is asked),
:mod:`~bicrl.active.information` (what an answer would tell), :mod:`~bicrl.active.loop`
(the rounds), :mod:`~bicrl.active.rounds` (one round's sampling),
:mod:`~bicrl.active.results` (what they return), :mod:`~bicrl.active.checks` (its
arguments). It drives a sampler, so it lives above :mod:`bicrl.samplers`, not in
:mod:`bicrl.analysis`.
"""

from bicrl.lazy_exports import lazy_exports

__all__ = [
    "STOP_REASONS",
    "STRATEGIES",
    "ActiveLearningResult",
    "Expert",
    "QueryRecord",
    "RoundMetrics",
    "active_learning",
    "active_learning_batch",
    "answer_file_expert",
    "boltzmann_expert",
    "final_posterior_datatree",
    "information_scores",
    "replay_expert",
    "select_query_state",
]

# Imported when first used (PEP 562), so that the command line reads STRATEGIES without JAX.
_MODULE_OF = {
    "answer_file_expert": "answer_file",
    "Expert": "experts",
    "QueryRecord": "experts",
    "boltzmann_expert": "experts",
    "replay_expert": "experts",
    "ActiveLearningResult": "results",
    "STOP_REASONS": "results",
    "RoundMetrics": "results",
    "active_learning": "loop",
    "active_learning_batch": "loop",
    "final_posterior_datatree": "results",
    "information_scores": "information",
    "STRATEGIES": "query",
    "select_query_state": "query",
}


__getattr__, __dir__ = lazy_exports(__name__, _MODULE_OF, globals(), __all__)
