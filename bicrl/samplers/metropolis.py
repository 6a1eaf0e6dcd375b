"""The Metropolis core shared by the bicrl kernels, written once.

In the spirit of BlackJAX's ``proposal.py`` and NumPyro's ``sa.py``: pure functions on
small NamedTuples, behind a thin kernel class.

- :func:`metropolis_accept`: the accept/reject test of a log Metropolis(-Hastings) ratio,
  NaN-safe (a NaN ratio is rejected, never an exception under ``jit``);
- :func:`select`: the proposal's or the current leaves of a pytree, by that test;
- :class:`MapEstimate` and :func:`update_map`: the highest log-joint state visited;
- :class:`MoveStats` and :func:`update_move_stats`: the running mean acceptance
  probability and the counts of proposed and accepted bit-flip and penalty moves;
- :func:`draw_is_flip` and :func:`flip_or_penalty`: the choice between a constraint move
  and a penalty move (``flip_ratio`` of the one per one of the other) and the proposal it makes;
- :class:`MetropolisKernel`: the ``MCMCKernel`` frame of Grid Walk and the chain-batched
  kernels (settings, ``model``, identity ``postprocess_fn``, move diagnostics).

Every function does its arithmetic in the order and dtypes the kernels used before they
shared it, so that their draws are bitwise unchanged (``tests/samplers/test_draw_hashes.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from numpyro.infer.mcmc import MCMCKernel

from bicrl.model.bicrl_model import CONSTRAINTS_SITE, PENALTY_SITE, bicrl_model
from bicrl.samplers.density import validate_move_settings
from bicrl.samplers.initialization import validate_init_strategy

__all__ = [
    "MapEstimate",
    "MetropolisInfo",
    "MetropolisKernel",
    "MoveStats",
    "draw_is_flip",
    "flip_or_penalty",
    "metropolis_accept",
    "running_mean",
    "select",
    "start_move_stats",
    "update_map",
    "update_move_stats",
]


class MetropolisInfo(NamedTuple):
    """The outcome of one accept/reject test.

    Attributes
    ----------
    log_ratio : Array, shape (...)
        The log ratio tested, NaN replaced by ``-inf``.
    accept_prob : Array, shape (...)
        ``min(1, exp(log_ratio))``.
    accept : Array, shape (...), bool
    """

    log_ratio: jnp.ndarray
    accept_prob: jnp.ndarray
    accept: jnp.ndarray


def metropolis_accept(rng_key, log_ratio, dtype) -> MetropolisInfo:
    """Accept with probability ``min(1, exp(log_ratio))``; a NaN ratio is rejected.

    Parameters
    ----------
    rng_key : jax.random key
        Used once, for one uniform per entry of ``log_ratio``.
    log_ratio : Array, shape (...)
        ``log pi(y) - log pi(x)`` (plus the log proposal correction for a Hastings move).
    dtype : floating dtype
        Of the uniform draw (the kernel's value-function dtype).

    Returns
    -------
    MetropolisInfo
    """
    # NaN (value iteration did not converge) must be a rejection: NaN < u is False, but
    # exp(min(NaN, 0)) would report a NaN acceptance probability.
    log_ratio = jnp.where(jnp.isnan(log_ratio), -jnp.inf, log_ratio)
    accept_prob = jnp.exp(jnp.minimum(log_ratio, 0.0))
    accept = jnp.log(jax.random.uniform(rng_key, jnp.shape(log_ratio), dtype)) < log_ratio
    return MetropolisInfo(log_ratio, accept_prob, accept)


def _aligned(mask, leaf):
    """``mask`` (shape ``(...)``) with trailing axes so that it broadcasts over ``leaf``'s leading ones."""
    return jnp.reshape(mask, jnp.shape(mask) + (1,) * (jnp.ndim(leaf) - jnp.ndim(mask)))


def select(mask, new, old):
    """``new`` where ``mask``, else ``old``, leaf by leaf of a pytree.

    Parameters
    ----------
    mask : Array, shape (...), bool
        Over the leading axes of every leaf (one per replica, or a scalar).
    new, old : pytree
        Of the same structure; each leaf of shape ``mask.shape + (...)``.
    """
    return jax.tree.map(lambda new_leaf, old_leaf: jnp.where(_aligned(mask, new_leaf), new_leaf, old_leaf), new, old)


class MapEstimate(NamedTuple):
    """The highest log-joint state visited so far (the MAP estimate).

    Attributes
    ----------
    z : dict
        Its latent values (constrained).
    potential_energy : Array, shape ()
        Minus its log joint.
    """

    z: dict
    potential_energy: jnp.ndarray


def update_map(map_estimate: MapEstimate, z, potential_energy) -> MapEstimate:
    """``map_estimate``, or the new state ``(z, potential_energy)`` where it has a higher log joint."""
    is_new_map = potential_energy < map_estimate.potential_energy
    return MapEstimate(
        z=select(is_new_map, z, map_estimate.z),
        potential_energy=jnp.where(is_new_map, potential_energy, map_estimate.potential_energy),
    )


class MoveStats(NamedTuple):
    """Move counters of a flip-or-penalty kernel (diagnostics; the next step does not need the counts).

    Attributes
    ----------
    mean_accept_prob : Array, shape ()
        Running mean of ``accept_prob``.
    flip_proposals, flip_accepts : Array, shape (), int32
        Proposed and accepted constraint moves.
    penalty_proposals, penalty_accepts : Array, shape (), int32
        The same for penalty moves.
    """

    mean_accept_prob: jnp.ndarray
    flip_proposals: jnp.ndarray
    flip_accepts: jnp.ndarray
    penalty_proposals: jnp.ndarray
    penalty_accepts: jnp.ndarray


def start_move_stats(log_joint) -> MoveStats:
    """Zero counters shaped like ``log_joint`` (``()``, or ``(C,)`` for a batch of chains)."""
    zero = jnp.zeros(jnp.shape(log_joint), jnp.int32)
    return MoveStats(jnp.zeros_like(log_joint), zero, zero, zero, zero)


def running_mean(mean, value, i):
    """The mean of ``i`` values from the mean of the first ``i - 1`` and the ``i``-th ``value``."""
    return mean + (value - mean) / i


def update_move_stats(stats: MoveStats, i, accept_prob, is_flip, accept) -> MoveStats:
    """Count step ``i`` (1-based): its move kind ``is_flip``, its ``accept`` and ``accept_prob``."""
    return MoveStats(
        mean_accept_prob=running_mean(stats.mean_accept_prob, accept_prob, i),
        flip_proposals=stats.flip_proposals + is_flip,
        flip_accepts=stats.flip_accepts + (is_flip & accept),
        penalty_proposals=stats.penalty_proposals + ~is_flip,
        penalty_accepts=stats.penalty_accepts + (~is_flip & accept),
    )


# NumPyro's kernels keep ``mean_accept_prob`` on the state itself (``extra_fields=("mean_accept_prob",)``
# is how its users collect it); the states that nest it in MoveStats keep it reachable there.
mean_accept_prob_of_stats = property(lambda state: state.stats.mean_accept_prob, doc="``stats.mean_accept_prob``.")


def draw_is_flip(rng_key, flip_ratio: float, shape=()):
    """Whether each move is a constraint move: probability ``flip_ratio / (flip_ratio + 1)`` (Algorithm 1)."""
    return jax.random.uniform(rng_key, shape) < flip_ratio / (flip_ratio + 1.0)


def flip_or_penalty(z: dict, is_flip, flipped, moved_penalty) -> dict:
    """The proposal: ``z`` with the bits ``flipped`` where ``is_flip``, else with the penalty ``moved_penalty``.

    Parameters
    ----------
    z : dict
        Current latent values; ``constraints`` of shape ``is_flip.shape + (S,)``.
    is_flip : Array, shape (...), bool
        One move kind per point (a scalar, or one per replica).
    flipped : Array, shape (..., S)
    moved_penalty : Array, shape (...)
    """
    constraints = z[CONSTRAINTS_SITE]
    return {
        **z,
        CONSTRAINTS_SITE: jnp.where(_aligned(is_flip, constraints), flipped, constraints),
        PENALTY_SITE: jnp.where(is_flip, z[PENALTY_SITE], moved_penalty),
    }


class MetropolisKernel(MCMCKernel):
    """The frame of the bicrl Metropolis kernels: move settings, model, identity postprocessing.

    A subclass calls :meth:`_configure` first in its ``__init__`` (it validates the
    settings every kernel has, in the order of their error messages); a state with a
    ``stats`` field (:class:`MoveStats`) gets move acceptance rates from the default
    :meth:`get_diagnostics_str` (shown beside a one-chain progress bar).
    """

    sample_field = "z"

    def _configure(self, model=bicrl_model, flip_ratio: float = 20.0, step_size: float = 1.0, init: str = "all_off"):
        """Validate and keep the settings every kernel has.

        Raises
        ------
        ValueError
            Naming ``flip_ratio``, ``step_size`` or ``init``.
        """
        flip_ratio, step_size = validate_move_settings(flip_ratio, step_size)
        init = validate_init_strategy(init)
        self._model = model
        self.flip_ratio = flip_ratio
        self.step_size = step_size
        self.init_strategy = init
        self._beta_prior = None

    @property
    def model(self):
        return self._model

    def postprocess_fn(self, model_args, model_kwargs):
        # The kernels move in constrained space: the latent values are the samples.
        return lambda z: z

    def get_diagnostics_str(self, state):
        stats = getattr(state, "stats", None)
        if stats is None:
            # A kernel without move counters (the toy of the package docstring): NumPyro's empty default.
            return super().get_diagnostics_str(state)
        flip_rate = int(stats.flip_accepts) / max(int(stats.flip_proposals), 1)
        penalty_rate = int(stats.penalty_accepts) / max(int(stats.penalty_proposals), 1)
        return f"flip acc. {flip_rate:.2f}, penalty acc. {penalty_rate:.2f}"
