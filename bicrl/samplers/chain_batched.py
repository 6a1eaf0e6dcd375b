"""The shared frame of the kernels that batch their own chains (informed, multiflip, tempered).

Such a kernel keeps every chain's state with a leading chain axis and evaluates all the
points its chains need in one flat batch of warm-started solves
(:func:`~bicrl.samplers.density.evaluate_batch`): ``chain_method="vectorized"`` hands it a
batch of keys, and one chain is a batch of one. A subclass provides ``_init_chains`` (the
first state of every chain from its key and starting point) and ``_sample_chains`` (one
step of every chain).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from numpyro.util import is_prng_key

from bicrl.model.bicrl_model import CONSTRAINTS_SITE
from bicrl.samplers.density import check_finite_start, evaluate_batch, find_beta_prior, penalty_prior_of
from bicrl.samplers.initialization import initial_latent_values
from bicrl.samplers.metropolis import MetropolisKernel

__all__ = ["ChainBatchedKernel"]


class ChainBatchedKernel(MetropolisKernel):
    """Base class: ``init``/``sample`` for one chain or a batch, and the flat batch of solves.

    Subclasses call ``_configure`` (see :class:`~bicrl.samplers.metropolis.MetropolisKernel`;
    ``_beta_prior`` and ``_penalty_prior`` are found by :meth:`init`) and implement ``_init_chains(keys,
    init_params, model_args, model_kwargs)`` and ``_sample_chains(states, model_args,
    model_kwargs)``, both over a leading chain axis.
    """

    # Whether the subclass moves a latent ``beta`` (a model with a ``beta_prior``); the others refuse one.
    moves_rationality = False
    # Whether the subclass moves per-task penalties (a model with a ``task_membership``).
    moves_task_penalties = False

    def init(self, rng_key, num_warmup, init_params, model_args, model_kwargs):
        self._beta_prior = find_beta_prior(
            self._model,
            model_args,
            model_kwargs,
            type(self).__name__,
            latent_rationality=self.moves_rationality,
            task_penalties=self.moves_task_penalties,
        )
        self._penalty_prior = penalty_prior_of(self._model, model_args, model_kwargs)
        single_chain = is_prng_key(rng_key)
        keys = rng_key[None] if single_chain else rng_key
        if init_params is not None and single_chain:
            init_params = jax.tree.map(lambda x: jnp.asarray(x)[None], init_params)
        # Jitted: run eagerly, the cold solves and the prior trace would dispatch op by op.
        state = jax.jit(lambda keys, params: self._init_chains(keys, params, model_args, model_kwargs))(
            keys, init_params
        )
        if single_chain:
            state = jax.tree.map(lambda x: x[0], state)
            self._sample_fn = self._sample_one
        else:
            # chain_method="vectorized": a batch of keys; the kernel batches its chains itself.
            self._sample_fn = self._sample_chains
        check_finite_start(state.potential_energy)
        return state

    def sample(self, state, model_args, model_kwargs):
        return self._sample_fn(state, model_args, model_kwargs)

    def _split_keys_and_redraw_probability(self, states, model_args, model_kwargs):
        """Give every chain its step's key, after a conjugate Gibbs draw of ``constraint_probability``.

        Under a Beta prior the shared probability is redrawn first, with a key of its own, by
        the subclass's ``_resample_probability(keys, states, model_args, model_kwargs)``.
        """
        key_gibbs, key_step = jax.vmap(jax.random.split, out_axes=1)(states.rng_key)
        states = states._replace(rng_key=key_step)
        if self._beta_prior is not None:
            states = self._resample_probability(key_gibbs, states, model_args, model_kwargs)
        return states

    def _sample_one(self, state, model_args, model_kwargs):
        states = jax.tree.map(lambda x: x[None], state)
        return jax.tree.map(lambda x: x[0], self._sample_chains(states, model_args, model_kwargs))

    def _starting_points(self, keys, init_params, model_args, model_kwargs):
        """``(z, key_state)``: every chain's starting latent values and the key of its first step.

        The same split as GridWalk's, so that one key gives one start for every kernel.
        """
        key_init, key_state = jax.vmap(jax.random.split, out_axes=1)(keys)
        if init_params is None:
            init_params = jax.vmap(
                lambda key: initial_latent_values(key, self._model, model_args, model_kwargs, self.init_strategy)
            )(key_init)
        z = {name: jnp.asarray(value) for name, value in init_params.items()}
        z[CONSTRAINTS_SITE] = z[CONSTRAINTS_SITE].astype(jnp.int32)
        return z, key_state

    def _evaluate_chains(self, params, warm_starts, model_args, model_kwargs):
        """Evaluate ``(chains, points per chain)`` points in one flat batch of solves."""
        n_chains, n_points = warm_starts.shape[:2]
        flat = jax.tree.map(lambda x: x.reshape(n_chains * n_points, *x.shape[2:]), (params, warm_starts))
        parts = evaluate_batch(self._model, model_args, model_kwargs, *flat)
        return jax.tree.map(lambda x: x.reshape(n_chains, n_points, *x.shape[1:]), parts)

    def _evaluate_one_per_chain(self, z, warm_starts, model_args, model_kwargs):
        """Evaluate one point per chain: ``z`` with a leading chain dim, ``warm_starts`` of shape (C, S).

        Returns
        -------
        DensityParts
            Each field with the leading chain dimension ``C`` only.
        """
        parts = self._evaluate_chains(
            jax.tree.map(lambda x: x[:, None], z), warm_starts[:, None], model_args, model_kwargs
        )
        return jax.tree.map(lambda x: x[:, 0], parts)
