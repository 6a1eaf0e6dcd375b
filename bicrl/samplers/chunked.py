"""``numpyro.infer.MCMC`` that samples in jitted chunks compiled once.

NumPyro's :class:`~numpyro.infer.MCMC` compiles its whole loop again on every ``run``, and
with one chain and the progress bar on it steps in a Python loop, one dispatch per
iteration. :class:`ChunkedMCMC` keeps NumPyro's interface (``run``, ``warmup``,
``get_samples``, ``get_extra_fields``, ``last_state``, ``post_warmup_state``,
``print_summary``, :func:`arviz.from_numpyro`) and takes any
:class:`~numpyro.infer.mcmc.MCMCKernel`, but runs the kernel in chunks of ``chunk_size``
steps: one jitted ``fori_loop`` with a dynamic trip count, compiled once per
``(chunk_size, fields)`` and reused by every chunk and every later ``run`` on the same
arguments. Between chunks it updates the progress bar, calls ``chunk_callback`` (the
checkpoints of ``bicrl infer --checkpoint-every``) and can be interrupted with Ctrl-C
without losing the draws already made. Each chunk is queued (dispatch is asynchronous)
before the previous one's draws are fetched, so that the host's work between chunks
overlaps the device's.

A step does the same arithmetic whatever the chunking, so the draws do not depend on
``chunk_size`` (tested), and a run resumed from a checkpoint (:meth:`ChunkedMCMC.resume_from`)
continues the very same Markov chain.

Several chains (``chain_method``; how each is run: :mod:`bicrl.samplers.chain_dispatch`):

- ``"vectorized"``: the kernel gets a batch (kernels such as :class:`~bicrl.samplers.GridWalk`
  vectorise themselves). Good on accelerators; on CPU a batch of value-iteration solves runs
  until its slowest member converges.
- ``"sequential"``: ``lax.map`` over chains, each with its own solver loop.
- ``"parallel"``: the chains spread over the local devices, any number of them. On CPU
  (where the devices are the host's cores) every chain is its own asynchronous call of the
  one-chain chunk, on device ``chain % n_devices``, so that the devices take their chains in
  turn side by side. On accelerators the chain axis is sharded over the devices
  (``jax.shard_map`` in one ``jit``), each vectorising its share. On CPU, JAX sees one
  device unless ``numpyro.set_host_device_count(n)`` (or
  ``XLA_FLAGS=--xla_force_host_platform_device_count=n``) ran before JAX started;
  ``bicrl infer --chains`` does that.
- a callable such as ``jax.vmap`` maps the one-chain chunk (NumPyro's Gibbs-type kernels
  refuse ``"vectorized"``).

Which one a registered kernel runs with is :func:`bicrl.samplers.registry.chain_method`;
what each costs is benchmark 2 of ``benchmarks/README.md``. Code that has its
``ChunkedMCMC`` built inside a callee gets checkpoints, resumption and progress by passing
the callee a :class:`~bicrl.samplers.hooks.RunHooks` (``run_kernel(..., hooks=...)``).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from numpyro.infer import MCMC
from numpyro.util import is_prng_key, nested_attrgetter

from bicrl.samplers.chain_dispatch import (
    ChainDispatch,
    chain_devices,
    chain_first,
    chunk_over_chains,
    concatenate_blocks,
    draws_on_device,
)
from bicrl.samplers.chunk_progress import DEFAULT_PROGRESS_UPDATES, ChunkProgress
from bicrl.samplers.mcmc_contract import (
    check_settings,
    collected_fields,
    default_chain_method,
    is_traced,
    same_leaves,
    thinned_steps,
    vmap_over_chains,
)
from bicrl.samplers.numpyro_internals import (
    collected_field_names,
    kept_step_range,
    kernel_awaits_init,
    prepare_for_init,
    record_run_arguments,
    refresh_kept_step_range,
    release_draws,
    store_draws,
    stored_draws,
    stored_last_state,
    warmup_state,
)
from bicrl.samplers.restore import restored_state

__all__ = ["ChunkedMCMC", "ChunkProgress", "DEFAULT_PROGRESS_UPDATES"]


class ChunkedMCMC(MCMC):
    """:class:`numpyro.infer.MCMC` that samples in jitted chunks (compiled once), with progress and hooks.

    Parameters
    ----------
    sampler : numpyro.infer.mcmc.MCMCKernel
    num_warmup, num_samples, num_chains, thinning, postprocess_fn, chain_method, progress_bar
        As in :class:`numpyro.infer.MCMC`, but the default ``chain_method`` is
        ``"vectorized"`` (NumPyro's is ``"parallel"``), or ``"sequential"`` for a kernel that
        cannot vectorise (:func:`~bicrl.samplers.mcmc_contract.default_chain_method`). With
        ``thinning``, every step's draw is still made within a chunk; the thinned ones are kept.
    progress_rate : int, optional
        The progress bar advances once per chunk: with no ``chunk_size``, this is the
        chunk size.
    jit_model_args : bool
        Accepted for NumPyro's interface; the chunks are compiled per model-argument value
        whatever it is (a run on new data compiles again; the draws are the same).
    chunk_size : int, optional
        Kernel steps per jitted chunk; default: ``progress_rate``, else the run in about
        :data:`DEFAULT_PROGRESS_UPDATES` chunks. The draws do not depend on it.

    Notes
    -----
    ``tests/samplers/test_mcmc_contract.py`` runs each behaviour on both classes;
    ``benchmarks/numpyro_conformance.py`` runs NumPyro's own MCMC tests with this class in
    place of ``MCMC`` (issue 21). Differences: the default ``chain_method``, ``jit_model_args`` and
    ``progress_rate`` as above; ``run`` inside a user's ``jax.jit`` (traced arguments) is
    NumPyro's own loop, without chunks, ``chunk_callback`` or Ctrl-C (each chunk's draws go to
    the host, which a traced run cannot do). Pickling drops the compiled chunks (as NumPyro its
    cache).

    Attributes
    ----------
    chunk_callback : callable or None
        Called as ``chunk_callback(progress: ChunkProgress)`` after every chunk.
    interrupted : bool
        Whether the last ``run`` was stopped by Ctrl-C (its draws so far are kept).
    """

    def __init__(
        self,
        sampler,
        *,
        num_warmup: int,
        num_samples: int,
        num_chains: int = 1,
        thinning: int = 1,
        postprocess_fn=None,
        chain_method=None,
        progress_bar: bool = True,
        progress_rate: int | None = None,
        jit_model_args: bool = False,
        chunk_size: int | None = None,
    ):
        chain_method = default_chain_method(sampler) if chain_method is None else chain_method
        check_settings(chunk_size, progress_rate, chain_method)
        # NumPyro falls back (with a warning) from "parallel" without a device per chain; this
        # class spreads any number of chains over the devices there are, so keep the request.
        super().__init__(
            sampler,
            num_warmup=num_warmup,
            num_samples=num_samples,
            num_chains=num_chains,
            thinning=thinning,
            postprocess_fn=postprocess_fn,
            chain_method="sequential" if chain_method == "parallel" else chain_method,
            progress_bar=progress_bar,
            progress_rate=progress_rate,
            jit_model_args=jit_model_args,
        )
        self.chain_method = chain_method
        chunk_size = progress_rate if chunk_size is None else chunk_size
        self.chunk_size = None if chunk_size is None else int(chunk_size)
        self.chunk_callback = None
        self.interrupted = False
        self._resume = None
        self._position = None
        self._compiled = {}

    def __getstate__(self):
        # The compiled chunks close over local functions (unpicklable), as NumPyro's `_cache`
        # does: dropped, they are compiled again by the next run.
        state = super().__getstate__()
        state["_compiled"] = {}
        return state

    # ------------------------------------------------------------------ public additions

    def resume_from(self, progress: ChunkProgress) -> None:
        """Make the next :meth:`run` continue ``progress`` (a checkpoint) instead of starting afresh.

        ``run`` must then get the same model arguments; its ``rng_key`` is ignored (the
        state carries the key). The kernel is initialised again (to set up its internals),
        and the saved state replaces the fresh one after a structure check.
        """
        self._resume = progress

    # ------------------------------------------------------------------ chain handling

    def _chain_keys(self, rng_key):
        if self.num_chains > 1 and is_prng_key(rng_key):
            return jax.random.split(rng_key, self.num_chains)
        return rng_key

    def _dispatches_per_chain(self) -> bool:
        """``"parallel"`` on CPU: every chain its own call, on its own device (``ChainDispatch``)."""
        return self.chain_method == "parallel" and self.num_chains > 1 and jax.default_backend() == "cpu"

    def _initial_state(self, rng_key, init_params, args, kwargs):
        keys = self._chain_keys(rng_key)

        prepare_for_init(self.sampler)

        def init(key, params):
            return self.sampler.init(key, self.num_warmup, params, model_args=args, model_kwargs=kwargs)

        if self.num_chains == 1 or self.chain_method == "vectorized":
            return init(keys, init_params)
        # One compilation for all chains; a one-chain init per chain would compile num_chains times.
        mapped_init = self.chain_method if callable(self.chain_method) else jax.vmap
        state = mapped_init(init)(keys, init_params)
        energies = getattr(state, "potential_energy", None)
        if energies is not None and not np.all(np.isfinite(np.asarray(energies))):
            raise ValueError(
                "init_params: a chain's starting point has zero posterior density or a NaN log joint "
                f"(potential energy {np.asarray(energies).tolist()})"
            )
        return state

    # ------------------------------------------------------------------ the chunk

    def _chunk_function(self, args, kwargs, collect_fields, remove_sites, chunk_size):
        key = (chunk_size, collect_fields, remove_sites)
        cached = self._compiled.get(key)
        if cached is not None and cached[0] is args and cached[1] is kwargs:
            return cached[2]
        # The same arguments as the cached run's (same objects, or equal values).
        if cached is not None and same_leaves(cached[0], args) and same_leaves(cached[1], kwargs):
            self._compiled[key] = (args, kwargs, cached[2])
            return cached[2]

        sampler = self.sampler
        vectorized = self.chain_method == "vectorized" and self.num_chains > 1
        postprocess = self.postprocess_fn or sampler.postprocess_fn(args, kwargs)
        if vectorized:
            postprocess = vmap_over_chains(postprocess, self.num_chains)
        getters = [nested_attrgetter(name) for name in collect_fields]

        def collect(state):
            fields = [get(state) for get in getters]
            sample = postprocess(fields[0])
            if remove_sites:
                sample = {name: value for name, value in sample.items() if name not in remove_sites}
            return (sample, *fields[1:])

        def one_chunk(state, n_steps):
            shapes = jax.eval_shape(collect, state)
            buffer = jax.tree.map(lambda leaf: jnp.zeros((chunk_size,) + leaf.shape, leaf.dtype), shapes)

            def body(step, carry):
                state, buffer = carry
                state = sampler.sample(state, args, kwargs)
                buffer = jax.tree.map(lambda stored, value: stored.at[step].set(value), buffer, collect(state))
                return state, buffer

            return lax.fori_loop(0, n_steps, body, (state, buffer))

        # "parallel" on CPU: one call per chain, each on its device. A method decides, so that
        # a test can force the accelerators' sharded layout on CPU.
        devices = chain_devices(self.num_chains) if self._dispatches_per_chain() else None
        function = chunk_over_chains(one_chunk, self.num_chains, self.chain_method, devices)
        self._compiled[key] = (args, kwargs, function)
        return function

    # ------------------------------------------------------------------ run

    def run(self, rng_key, *args, extra_fields=(), init_params=None, **kwargs):
        """Run the sampler in chunks and collect the draws (see :meth:`numpyro.infer.MCMC.run`).

        Inside a user's ``jax.jit`` this is NumPyro's ``MCMC.run`` (:meth:`_run_traced`).

        Raises
        ------
        KeyboardInterrupt
            After Ctrl-C, once the draws made so far are stored (``interrupted`` is set).
        """
        if is_traced(rng_key, args, kwargs, init_params):
            return self._run_traced(rng_key, *args, extra_fields=extra_fields, init_params=init_params, **kwargs)
        record_run_arguments(self, args, kwargs)
        self.interrupted = False
        lower, upper = kept_step_range(self)
        after_warmup = warmup_state(self)
        if after_warmup is not None:
            lower, upper = 0, self.num_samples
        collect_fields, remove_sites = collected_fields(*collected_field_names(self), extra_fields)

        resume, self._resume = self._resume, None
        if resume is not None:
            prototype = self._initial_state(rng_key, init_params, args, kwargs)
            state = restored_state(resume.state, prototype)
            steps_done, lower, upper = resume.steps_done, resume.first_kept_step, resume.total_steps
            draws = [jax.tree.map(np.asarray, dict(resume.draws))] if resume.draws else []
        elif after_warmup is not None:
            if kernel_awaits_init(self.sampler):
                # An unpickled (or new) kernel is set up first, as NumPyro's run does; its state is dropped.
                self._initial_state(rng_key, init_params, args, kwargs)
            keys = self._chain_keys(rng_key)
            # An ensemble kernel's state holds one key for all its chains (as in NumPyro's run).
            keys = keys[0] if self.sampler.is_ensemble_kernel and self.num_chains > 1 else keys
            state = after_warmup._replace(rng_key=keys)
            steps_done, draws = 0, []
        else:
            state = self._initial_state(rng_key, init_params, args, kwargs)
            steps_done, draws = 0, []

        chunk_size = self.chunk_size or max(1, math.ceil(upper / DEFAULT_PROGRESS_UPDATES))
        chunk_size = max(1, min(chunk_size, upper))
        function = self._chunk_function(args, kwargs, collect_fields, remove_sites, chunk_size)
        join = split = lambda state: state  # noqa: E731
        if isinstance(function, ChainDispatch):
            state, join, split = function.split(state), function.join, function.split
        check_steps = self._chain_check_steps(upper)
        bar = self._progress_bar(upper, steps_done)
        committed = (state, draws, steps_done)
        # The previous run's draws are replaced at the end; released now, they do not add
        # to this run's peak memory.
        release_draws(self)

        def dispatch(state, done):
            # A numpy trip count: a jnp scalar would cost an eager dispatch per chunk.
            n_steps = min([chunk_size, upper - done] + [step - done for step in check_steps if step > done])
            return function(state, np.asarray(n_steps, np.int32)), n_steps

        try:
            in_flight = dispatch(state, steps_done) if steps_done < upper else None
            while in_flight is not None:
                (new_state, buffer), n_steps = in_flight
                # The next chunk is queued before this one's draws are fetched, so that the
                # host's work between chunks overlaps the device's (dispatch is asynchronous);
                # an interrupted run drops the queued chunk.
                finished = steps_done + n_steps
                at_check = finished in check_steps
                in_flight = dispatch(new_state, finished) if finished < upper and not at_check else None
                kept_from = max(lower - steps_done, 0)
                new_draws = draws
                if kept_from < n_steps:
                    # On the host: eager device ops would cost a dispatch each, every chunk.
                    block = chain_first(jax.device_get(buffer), collect_fields, self.num_chains, self.chain_method)
                    if self.thinning == 1:
                        block = jax.tree.map(lambda leaf, a=kept_from, b=n_steps: leaf[:, a:b], block)
                    else:
                        kept = thinned_steps(steps_done, finished, lower, upper, self.thinning)
                        block = jax.tree.map(lambda leaf, kept=kept: leaf[:, kept], block)
                    new_draws = draws + [block]
                jax.block_until_ready(new_state)
                if at_check:
                    # Across chains, so between chunks: the next chunk starts from the checked states.
                    new_state = split(self.sampler.check_chains(join(new_state)))
                    in_flight = dispatch(new_state, finished) if finished < upper else None
                # One assignment, so that Ctrl-C leaves either the old or the new chunk, never half.
                committed = (new_state, new_draws, finished)
                state, draws, steps_done = committed
                if bar is not None:
                    bar.update(n_steps)
                    if self.num_chains == 1:
                        bar.set_postfix_str(self.sampler.get_diagnostics_str(state), refresh=False)
                if self.chunk_callback is not None:
                    self.chunk_callback(
                        ChunkProgress(steps_done, upper, lower, join(state), concatenate_blocks(draws, collect_fields))
                    )
        except KeyboardInterrupt:
            self.interrupted = True
            state, draws, steps_done = committed
            raise
        finally:
            if bar is not None:
                bar.close()
            self._store(join(state), draws, collect_fields)
            self._position = (steps_done, upper, lower)
            refresh_kept_step_range(self)

    def _run_traced(self, rng_key, *args, **kwargs):
        """A run inside a user's ``jax.jit``: NumPyro's own loop (no chunks, hooks or Ctrl-C there).

        ``"parallel"`` runs as ``"sequential"``, as NumPyro's constructor falls back to on one
        device (its ``pmap`` does not run under ``jit`` on CPU).
        """
        chain_method = self.chain_method
        self.chain_method = "sequential" if chain_method == "parallel" else chain_method
        try:
            super().run(rng_key, *args, **kwargs)
        finally:
            self.chain_method = chain_method

    def progress(self) -> ChunkProgress:
        """Where the last ``run`` stopped (complete or interrupted), as a checkpoint would hold it."""
        if self._position is None:
            raise RuntimeError("progress: run has not been called")
        steps_done, total_steps, first_kept_step = self._position
        draws = {
            name: jax.tree.map(np.asarray, value)
            for name, value in (stored_draws(self) or {}).items()
            if value is not None
        }
        return ChunkProgress(steps_done, total_steps, first_kept_step, stored_last_state(self), draws)

    def _chain_check_steps(self, upper: int) -> tuple[int, ...]:
        """The steps after which the kernel's ``check_chains`` looks across the chains (warm-up only).

        A kernel may define ``chain_check_steps(num_warmup)`` and ``check_chains(states)``
        (:class:`~bicrl.samplers.gibbs.GibbsSweep` restarts trapped chains so). They need the
        steps counted from the first warm-up step: not after :meth:`warmup`, whose run
        starts at the first kept draw.
        """
        steps_of = getattr(self.sampler, "chain_check_steps", None)
        if steps_of is None or self.num_chains == 1 or warmup_state(self) is not None:
            return ()
        return tuple(step for step in steps_of(self.num_warmup) if 0 < step < upper)

    def _progress_bar(self, total: int, done: int):
        if not self.progress_bar:
            return None
        from tqdm.auto import tqdm

        return tqdm(total=total, initial=done, desc="sample", unit="step", leave=False)

    def _store(self, state, draws, collect_fields):
        store_draws(self, state, *draws_on_device(draws, collect_fields))
