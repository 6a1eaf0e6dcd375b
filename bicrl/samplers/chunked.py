"""``numpyro.infer.MCMC`` that samples in jitted chunks compiled once.

NumPyro's :class:`~numpyro.infer.MCMC` builds a fresh closure on every ``run`` (so the
whole loop is compiled again each time: ~1.5 s of a 1.8 s run of the paper's workload),
and with one chain and the progress bar on it steps in a Python loop, one dispatch per
iteration (tens of microseconds each, more than a Grid-Walk step costs). :class:`ChunkedMCMC`
keeps NumPyro's interface (``run``, ``warmup``, ``get_samples``, ``get_extra_fields``,
``last_state``, ``post_warmup_state``, ``print_summary``, :func:`arviz.from_numpyro`) and
any :class:`~numpyro.infer.mcmc.MCMCKernel`, but runs the kernel in chunks of
``chunk_size`` steps: one jitted ``fori_loop`` with a dynamic trip count, compiled once
per ``(chunk_size, fields)`` and reused by every chunk and every later ``run`` on the same
arguments. Between chunks it updates the progress bar, calls ``chunk_callback`` (the
checkpoints of ``bicrl infer --checkpoint-every``) and can be interrupted with Ctrl-C
without losing the draws already made. Each chunk is queued (dispatch is asynchronous)
before the previous one's draws are fetched, so that this host work overlaps the
device's: the 4000 steps of the paper's workload in 10 chunks cost what one chunk costs
(benchmarks/paper_workload.py; the serial loop added ~1.5 ms a chunk).

A step does the same arithmetic whatever the chunking, so the draws do not depend on
``chunk_size`` (tested), and a run resumed from a checkpoint (:meth:`ChunkedMCMC.resume_from`)
continues the very same Markov chain.

Several chains (``chain_method``):

- ``"vectorized"``: the kernel gets a batch (kernels such as :class:`~bicrl.samplers.GridWalk`
  vectorise themselves). Good on accelerators; on CPU a batch of value-iteration solves runs
  until its slowest member converges, so that 4 chains cost ~6x one chain there
  (benchmarks/chains.py).
- ``"sequential"``: ``lax.map`` over chains, each with its own solver loop (4 chains
  3.4-3.9x one chain on one CPU device).
- ``"parallel"``: the chains spread over the local devices, any number of them. On CPU
  (where the devices are the host's cores) every chain is its own asynchronous call of the
  one-chain chunk, on device ``chain % n_devices``, so that the devices take their chains in
  turn side by side: on 2 cores seen as 2 devices, 4 chains cost 2.1-2.2x one chain (2.0x
  is the floor: two chains a core). On accelerators the chain axis is sharded over the
  devices (``jax.shard_map`` in one ``jit``; the devices used are the largest divisor of the
  chain count that there are devices for), each vectorising its share. On CPU, JAX sees one
  device unless ``numpyro.set_host_device_count(n)`` (or
  ``XLA_FLAGS=--xla_force_host_platform_device_count=n``) ran before JAX started;
  ``bicrl infer --chains`` does that.
- a callable such as ``jax.vmap`` maps the one-chain chunk (NumPyro's Gibbs-type kernels
  refuse ``"vectorized"``).

Which one a registered kernel runs with is :func:`bicrl.samplers.registry.chain_method`.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import contextvars
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from numpyro.infer import MCMC
from numpyro.util import is_prng_key

__all__ = ["ChunkedMCMC", "ChunkProgress", "DEFAULT_PROGRESS_UPDATES", "RunHooks", "run_hooks"]

DEFAULT_PROGRESS_UPDATES = 10
"""Chunks per run when no ``chunk_size`` is given (the progress bar's resolution)."""


class ChunkProgress(NamedTuple):
    """Where a chunked run stands after a chunk (what a checkpoint holds).

    Attributes
    ----------
    steps_done : int
        Kernel steps done since the start of the run (warm-up included).
    total_steps : int
        Kernel steps the run will do.
    first_kept_step : int
        Steps before this one are discarded (warm-up).
    state
        The kernel state after ``steps_done`` steps (leading chain dimension with several chains).
    draws : dict
        Collected field -> array of shape ``(num_chains, kept_draws, ...)``, host (numpy) arrays.
    """

    steps_done: int
    total_steps: int
    first_kept_step: int
    state: Any
    draws: dict


def _nested_getter(field: str):
    names = field.split(".")

    def get(state):
        for name in names:
            state = getattr(state, name)
        return state

    return get


class RunHooks:
    """What :func:`run_hooks` applies to every :class:`ChunkedMCMC` run inside it (see there)."""

    def __init__(self, chunk_size=None, chunk_callback=None, resume=None, progress_bar=None):
        self.chunk_size = chunk_size
        self.chunk_callback = chunk_callback
        self.resume = resume
        self.progress_bar = progress_bar
        self.mcmc = None  # the ChunkedMCMC that ran last inside the block


_RUN_HOOKS: contextvars.ContextVar[RunHooks | None] = contextvars.ContextVar("bicrl_run_hooks", default=None)


@contextlib.contextmanager
def run_hooks(chunk_size=None, chunk_callback=None, resume=None, progress_bar=None):
    """Checkpointing, resuming and progress for runs made by code that builds its own MCMC.

    A command-line driver calls a sampler's run function (which builds a
    :class:`ChunkedMCMC`, as :func:`bicrl.samplers.run.run_kernel` does) inside this block;
    each such run takes ``chunk_size``, ``chunk_callback`` and ``progress_bar`` (where not
    None) and the first one resumes from ``resume`` (a :class:`ChunkProgress`). The hooks
    object is yielded; its ``mcmc`` attribute is the last run's MCMC, also when the run was
    interrupted, so that the driver can save what it has.
    """
    hooks = RunHooks(chunk_size, chunk_callback, resume, progress_bar)
    token = _RUN_HOOKS.set(hooks)
    try:
        yield hooks
    finally:
        _RUN_HOOKS.reset(token)


def _device_groups(num_chains: int) -> int:
    """Devices to spread ``num_chains`` chains over: the largest divisor of it with a device each."""
    devices = min(jax.local_device_count(), num_chains)
    return max(count for count in range(1, devices + 1) if num_chains % count == 0)


class ChunkedMCMC(MCMC):
    """:class:`numpyro.infer.MCMC` that samples in jitted chunks (compiled once), with progress and hooks.

    Parameters
    ----------
    sampler : numpyro.infer.mcmc.MCMCKernel
    num_warmup, num_samples, num_chains, chain_method, progress_bar
        As in :class:`numpyro.infer.MCMC` (``thinning`` is not supported).
    chunk_size : int, optional
        Kernel steps per jitted chunk; default: the run in about
        :data:`DEFAULT_PROGRESS_UPDATES` chunks. The draws do not depend on it.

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
        chain_method="vectorized",
        progress_bar: bool = True,
        chunk_size: int | None = None,
    ):
        if chunk_size is not None and (
            isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1
        ):
            raise ValueError(f"chunk_size must be an integer >= 1, got {chunk_size!r}")
        if not callable(chain_method) and chain_method not in ("vectorized", "sequential", "parallel"):
            raise ValueError(
                f"chain_method must be 'vectorized', 'sequential', 'parallel' or a callable, got {chain_method!r}"
            )
        # NumPyro falls back (with a warning) from "parallel" without a device per chain; this
        # class spreads any number of chains over the devices there are, so keep the request.
        super().__init__(
            sampler,
            num_warmup=num_warmup,
            num_samples=num_samples,
            num_chains=num_chains,
            chain_method="sequential" if chain_method == "parallel" else chain_method,
            progress_bar=progress_bar,
        )
        self.chain_method = chain_method
        self.chunk_size = None if chunk_size is None else int(chunk_size)
        self.chunk_callback = None
        self.interrupted = False
        self._resume = None
        self._position = None
        self._compiled = {}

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

    def _map_over_chains(self, function):
        """One chain's ``function(state)`` -> the same over a leading chain axis."""
        if self.num_chains == 1 or self.chain_method == "vectorized":
            return function
        if callable(self.chain_method):
            return self.chain_method(function)
        # "sequential" ("parallel" is handled in _chunk_function)
        return _sequential_map(function)

    def _dispatches_per_chain(self) -> bool:
        """``"parallel"`` on CPU: every chain its own call, on its own device (see :class:`_ChainDispatch`)."""
        return self.chain_method == "parallel" and self.num_chains > 1 and jax.default_backend() == "cpu"

    def _chain_devices(self) -> list:
        """The device of each chain when chains are dispatched one by one: the local devices in turn."""
        devices = jax.local_devices()
        return [devices[chain % len(devices)] for chain in range(self.num_chains)]

    def _initial_state(self, rng_key, init_params, args, kwargs):
        keys = self._chain_keys(rng_key)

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

    def _fields(self, extra_fields):
        sample_field = self._sample_field
        collect, remove = {}, {}
        for name in (sample_field,) + tuple(self._default_fields) + tuple(extra_fields):
            if name.startswith(f"~{sample_field}."):
                remove[name[len(sample_field) + 2 :]] = None
            else:
                collect[name] = None
        return tuple(collect), tuple(remove)

    def _chunk_function(self, args, kwargs, collect_fields, remove_sites, chunk_size):
        key = (chunk_size, collect_fields, remove_sites)
        cached = self._compiled.get(key)
        if cached is not None and cached[0] is args and cached[1] is kwargs:
            return cached[2]
        # The same arguments as the cached run's (same objects, or equal values).
        if cached is not None and _same_leaves(cached[0], args) and _same_leaves(cached[1], kwargs):
            self._compiled[key] = (args, kwargs, cached[2])
            return cached[2]

        sampler = self.sampler
        vectorized = self.chain_method == "vectorized" and self.num_chains > 1
        postprocess = sampler.postprocess_fn(args, kwargs)
        if vectorized:
            postprocess = jax.vmap(postprocess)
        getters = [_nested_getter(name) for name in collect_fields]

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

        if self._dispatches_per_chain():
            # One call per chain, each on its device (see _ChainDispatch).
            function = _ChainDispatch(one_chunk, self._chain_devices())
        elif self.chain_method == "parallel" and self.num_chains > 1:
            # The chain axis sharded over a mesh of devices, each vectorising its own chains:
            # the state stays sharded from chunk to chunk (a pmap needed eager reshapes of every
            # state leaf around each call, ~5 ms a chunk).
            groups = _device_groups(self.num_chains)
            mesh = jax.sharding.Mesh(np.asarray(jax.local_devices()[:groups]), ("chains",))
            chains = jax.sharding.PartitionSpec("chains")
            mapped = jax.shard_map(
                lambda states, n_steps: jax.vmap(lambda s: one_chunk(s, n_steps))(states),
                mesh=mesh,
                in_specs=(chains, jax.sharding.PartitionSpec()),
                out_specs=chains,
                check_vma=False,
            )
            function = jax.jit(mapped)

        else:
            # n_steps is a tracer closed over by the mapped function: unbatched, one trip count.
            function = jax.jit(lambda state, n_steps: self._map_over_chains(lambda s: one_chunk(s, n_steps))(state))
        self._compiled[key] = (args, kwargs, function)
        return function

    # ------------------------------------------------------------------ run

    def run(self, rng_key, *args, extra_fields=(), init_params=None, **kwargs):
        """Run the sampler in chunks and collect the draws (see :meth:`numpyro.infer.MCMC.run`).

        Raises
        ------
        KeyboardInterrupt
            After Ctrl-C, once the draws made so far are stored (``interrupted`` is set).
        """
        hooks = _RUN_HOOKS.get()
        if hooks is not None:
            hooks.mcmc = self
            self.chunk_size = hooks.chunk_size or self.chunk_size
            self.chunk_callback = hooks.chunk_callback or self.chunk_callback
            if hooks.progress_bar is not None:
                self.progress_bar = hooks.progress_bar
            if hooks.resume is not None:
                self._resume, hooks.resume = hooks.resume, None
        self._args, self._kwargs = args, kwargs
        self.interrupted = False
        lower = self._collection_params["lower"]
        upper = self._collection_params["upper"]
        if self._warmup_state is not None:
            lower, upper = 0, self.num_samples
        collect_fields, remove_sites = self._fields(extra_fields)

        resume, self._resume = self._resume, None
        if resume is not None:
            prototype = self._initial_state(rng_key, init_params, args, kwargs)
            state = _restored_state(resume.state, prototype)
            steps_done, lower, upper = resume.steps_done, resume.first_kept_step, resume.total_steps
            draws = [jax.tree.map(np.asarray, dict(resume.draws))] if resume.draws else []
        elif self._warmup_state is not None:
            state = self._warmup_state._replace(rng_key=self._chain_keys(rng_key))
            steps_done, draws = 0, []
        else:
            state = self._initial_state(rng_key, init_params, args, kwargs)
            steps_done, draws = 0, []

        chunk_size = self.chunk_size or max(1, math.ceil(upper / DEFAULT_PROGRESS_UPDATES))
        chunk_size = max(1, min(chunk_size, upper))
        function = self._chunk_function(args, kwargs, collect_fields, remove_sites, chunk_size)
        join = lambda state: state  # noqa: E731
        if isinstance(function, _ChainDispatch):
            state, join = function.split(state), function.join
        bar = self._progress_bar(upper, steps_done)
        committed = (state, draws, steps_done)
        # The previous run's draws are replaced at the end; released now, they do not add
        # to this run's peak memory.
        self._states = self._states_flat = None

        def dispatch(state, done):
            # A numpy trip count: a jnp scalar would cost an eager dispatch per chunk.
            n_steps = min(chunk_size, upper - done)
            return function(state, np.asarray(n_steps, np.int32)), n_steps

        try:
            in_flight = dispatch(state, steps_done) if steps_done < upper else None
            while in_flight is not None:
                (new_state, buffer), n_steps = in_flight
                # The next chunk is queued before this one's draws are fetched, so that the
                # host's work between chunks overlaps the device's (dispatch is asynchronous);
                # an interrupted run drops the queued chunk.
                finished = steps_done + n_steps
                in_flight = dispatch(new_state, finished) if finished < upper else None
                kept_from = max(lower - steps_done, 0)
                new_draws = draws
                if kept_from < n_steps:
                    # On the host: eager device ops would cost milliseconds a chunk in dispatches.
                    block = self._chain_first(jax.device_get(buffer), collect_fields)
                    block = jax.tree.map(lambda leaf, a=kept_from, b=n_steps: leaf[:, a:b], block)
                    new_draws = draws + [block]
                jax.block_until_ready(new_state)
                # One assignment, so that Ctrl-C leaves either the old or the new chunk, never half.
                committed = (new_state, new_draws, finished)
                state, draws, steps_done = committed
                if bar is not None:
                    bar.update(n_steps)
                    if self.num_chains == 1:
                        bar.set_postfix_str(self.sampler.get_diagnostics_str(state), refresh=False)
                if self.chunk_callback is not None:
                    self.chunk_callback(
                        ChunkProgress(steps_done, upper, lower, join(state), self._host_draws(draws, collect_fields))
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
            self._set_collection_params()

    def progress(self) -> ChunkProgress:
        """Where the last ``run`` stopped (complete or interrupted), as a checkpoint would hold it."""
        if self._position is None:
            raise RuntimeError("progress: run has not been called")
        steps_done, total_steps, first_kept_step = self._position
        draws = {
            name: jax.tree.map(np.asarray, value) for name, value in (self._states or {}).items() if value is not None
        }
        return ChunkProgress(steps_done, total_steps, first_kept_step, self._last_state, draws)

    def _progress_bar(self, total: int, done: int):
        if not self.progress_bar:
            return None
        from tqdm.auto import tqdm

        return tqdm(total=total, initial=done, desc="sample", unit="step", leave=False)

    def _chain_first(self, buffer, collect_fields):
        """A chunk's collected fields fetched to the host -> field -> block with a leading chain axis."""
        if isinstance(buffer, list):
            # One buffer per chain (_ChainDispatch): stacked here, on the host.
            blocks = [dict(zip(collect_fields, chain_buffer, strict=True)) for chain_buffer in buffer]
            return jax.tree.map(lambda *chains: np.stack(chains), *blocks)
        block = dict(zip(collect_fields, buffer, strict=True))
        if self.num_chains == 1:
            return jax.tree.map(lambda leaf: leaf[None], block)
        if self.chain_method == "vectorized":
            return jax.tree.map(lambda leaf: np.swapaxes(leaf, 0, 1), block)
        # Mapped chunks already have the chain axis first; the buffer's step axis is second.
        return block

    def _host_draws(self, draws, collect_fields) -> dict:
        return _concatenate_blocks(draws, collect_fields)

    def _store(self, state, draws, collect_fields):
        merged = _concatenate_blocks(draws, collect_fields)
        # The chunks' host blocks go before the device arrays are made, so that a run's draws
        # are held at most twice (100 x 100 grid, 4000 draws: 160 MB of constraints each).
        draws.clear()
        # may_alias: the merged host arrays are this run's own and aligned as XLA's CPU buffers
        # are, so the device arrays share their memory (no copy: 0.2 ms instead of 3-4 ms for
        # 4 x 4000 x 80 int32). The chains merged into one axis (NumPyro's get_samples default)
        # are views of the same memory, made here for the same reason (a reshape on the device
        # copies: 2-3 ms).
        flat = {
            name: jax.tree.map(lambda leaf: leaf.reshape((-1,) + leaf.shape[2:]), value)
            for name, value in merged.items()
        }
        merged, flat = jax.device_put((merged, flat), may_alias=True)
        if not merged:
            merged = flat = {name: None for name in collect_fields}
        self._last_state = state
        self._states = merged
        self._states_flat = flat


class _ChainDispatch:
    """The one-chain chunk called once per chain, each chain on its own device (CPU ``"parallel"``).

    On CPU the devices are the host's cores. One ``shard_map`` program over them ran 2 chains
    on 2 devices in 1.18-1.23x the time of one chain (its partitions contend inside XLA's
    CPU runtime), two separate calls on the two devices in 1.04-1.08x (measured side by
    side, same process, 2026-12-15; 1.2-1.3x later that day, when two processes took
    1.04-1.1x: executables side by side in one process run slower, see benchmarks/README.md).
    Calls are asynchronous, so the chains of a chunk run side by side, each device taking
    its chains in turn. The first chunk compiles one executable per
    device, in threads (XLA compiles without the interpreter lock); the one trace, which
    runs NumPyro's global effect handlers, is made before them on the calling thread, and
    the threads reuse it.

    Between chunks a chain's state is packed into one flat buffer per dtype (see
    :class:`_StatePacking`): ``jax.device_put`` costs ~20-50 us a buffer and every call
    ~2.5 us an argument or result, and a Grid-Walk state has 15 leaves.

    Parameters
    ----------
    one_chunk : callable
        ``one_chunk(state, n_steps) -> (state, buffer)`` for one chain (not jitted).
    devices : list
        The device of each chain.
    """

    def __init__(self, one_chunk, devices):
        self.devices = devices
        self._one_chunk = one_chunk
        self._packing = None
        self._chunk = None
        self._compiled_on = set()

    def split(self, state) -> list:
        """A state with a leading chain axis -> one packed state per chain, each on its device."""
        if self._packing is None:
            self._packing = packing = _StatePacking.of(jax.tree.map(lambda leaf: leaf[0], state), len(self.devices))
            one_chunk = self._one_chunk

            def packed_chunk(packed, n_steps):
                state, buffer = one_chunk(packing.unpack(packed), n_steps)
                return packing.pack(state), buffer

            self._chunk = jax.jit(packed_chunk)
        parts = self._packing.pack_chains(state)
        return [jax.device_put(part, device) for part, device in zip(parts, self.devices, strict=True)]

    def join(self, states):
        """The inverse of :meth:`split`: one state with a leading chain axis, on the default device."""
        home = jax.local_devices()[0]
        return self._packing.unpack_chains([jax.device_put(packed, home) for packed in states])

    def __call__(self, states, n_steps):
        """Queue the chunk of every chain; returns ``(new_states, buffers)``, two lists."""
        results = [None] * len(states)
        first_chain = {}
        for chain, device in enumerate(self.devices):
            if device not in self._compiled_on:
                first_chain.setdefault(device, chain)
        if len(first_chain) > 1:
            chains = list(first_chain.values())
            self._chunk.trace(states[chains[0]], n_steps)
            with concurrent.futures.ThreadPoolExecutor(len(chains)) as pool:
                calls = pool.map(lambda chain: self._chunk(states[chain], n_steps), chains)
                for chain, result in zip(chains, calls, strict=True):
                    results[chain] = result
        self._compiled_on.update(self.devices)
        for chain, state in enumerate(states):
            if results[chain] is None:
                results[chain] = self._chunk(state, n_steps)
        return [result[0] for result in results], [result[1] for result in results]


class _StatePacking(NamedTuple):
    """How one chain's state packs into one flat buffer per dtype, and back.

    PRNG keys travel as their raw key data and are wrapped again on unpacking, so that a
    round trip is exact, bit for bit. ``pack`` and ``unpack`` act on one chain's state
    (to be traced inside a jitted function); ``pack_chains`` and ``unpack_chains`` are
    jitted and act on a state with a leading chain axis and on a list of packed states.
    """

    pack: Any
    unpack: Any
    pack_chains: Any
    unpack_chains: Any

    @classmethod
    def of(cls, chain_state, n_chains: int) -> _StatePacking:
        leaves, tree = jax.tree.flatten(chain_state)
        key_impls = [jax.random.key_impl(leaf) if _is_key(leaf) else None for leaf in leaves]

        def raw_leaves(state):
            return [
                jax.random.key_data(leaf) if impl is not None else leaf
                for leaf, impl in zip(jax.tree.leaves(state), key_impls, strict=True)
            ]

        raw = raw_leaves(chain_state)
        shapes = [np.shape(leaf) for leaf in raw]
        dtypes = [jnp.result_type(leaf) for leaf in raw]
        groups = list(dict.fromkeys(dtypes))

        def pack(state):
            flat = [leaf.reshape(-1) for leaf in raw_leaves(state)]
            return tuple(
                jnp.concatenate([part for part, dtype in zip(flat, dtypes, strict=True) if dtype == group])
                for group in groups
            )

        def unpack(buffers):
            offsets = dict.fromkeys(groups, 0)
            leaves = []
            for shape, dtype, impl in zip(shapes, dtypes, key_impls, strict=True):
                start = offsets[dtype]
                offsets[dtype] = start + math.prod(shape)
                leaf = buffers[groups.index(dtype)][start : offsets[dtype]].reshape(shape)
                leaves.append(jax.random.wrap_key_data(leaf, impl=impl) if impl is not None else leaf)
            return jax.tree.unflatten(tree, leaves)

        def pack_chains(state):
            packed = jax.vmap(pack)(state)
            return [tuple(buffer[chain] for buffer in packed) for chain in range(n_chains)]

        def unpack_chains(parts):
            return jax.vmap(unpack)(tuple(jnp.stack(buffers) for buffers in zip(*parts, strict=True)))

        return cls(pack, unpack, jax.jit(pack_chains), jax.jit(unpack_chains))


def _sequential_map(function):
    return lambda states: lax.map(function, states)


def _concatenate_blocks(blocks, collect_fields) -> dict:
    """Field -> the blocks' draws concatenated along the step axis (axis 1), in fresh aligned arrays."""
    if not blocks:
        return {}

    def concatenate(*parts):
        shape = list(parts[0].shape)
        shape[1] = sum(part.shape[1] for part in parts)
        return np.concatenate(parts, axis=1, out=_aligned_empty(tuple(shape), parts[0].dtype))

    return {name: jax.tree.map(concatenate, *[block[name] for block in blocks]) for name in collect_fields}


def _aligned_empty(shape: tuple, dtype, alignment: int = 64) -> np.ndarray:
    """An uninitialised array whose data starts at a multiple of ``alignment`` bytes.

    ``jax.device_put(..., may_alias=True)`` shares a host array's memory only if it is
    aligned as XLA's CPU buffers are (64 bytes); numpy's allocations are aligned to 16 or 32.
    """
    dtype = np.dtype(dtype)
    size = math.prod(shape) * dtype.itemsize
    if size == 0:
        return np.empty(shape, dtype)  # nothing to share
    raw = np.empty(size + alignment, np.uint8)
    start = -raw.ctypes.data % alignment
    return raw[start : start + size].view(dtype).reshape(shape)


def _same_leaves(first, second) -> bool:
    first_leaves, first_tree = jax.tree.flatten(first)
    second_leaves, second_tree = jax.tree.flatten(second)
    if first_tree != second_tree:
        return False
    return all(_same_value(a, b) for a, b in zip(first_leaves, second_leaves, strict=True))


def _same_value(first, second) -> bool:
    """Identical, or equal in value: a validated copy of the same data must reuse the compilation."""
    if first is second:
        return True
    if hasattr(first, "shape") or hasattr(second, "shape"):
        if jnp.shape(first) != jnp.shape(second) or jnp.result_type(first) != jnp.result_type(second):
            return False
        if _is_key(first) or _is_key(second):
            return False
        return bool(np.array_equal(np.asarray(first), np.asarray(second)))
    try:
        return bool(first == second)
    except (TypeError, ValueError):
        return False


def _restored_state(saved, prototype):
    """``saved`` (a state or its leaves) checked against a fresh ``prototype`` state."""
    prototype_leaves, tree = jax.tree.flatten(prototype)
    saved_leaves = saved if isinstance(saved, (list, tuple)) and not hasattr(saved, "_fields") else None
    if saved_leaves is None:
        saved_leaves, saved_tree = jax.tree.flatten(saved)
        if saved_tree != tree:
            raise ValueError("checkpoint: the saved sampler state does not match this sampler's state")
    if len(saved_leaves) != len(prototype_leaves):
        raise ValueError("checkpoint: the saved sampler state does not match this sampler's state")
    restored = []
    for index, (leaf, fresh) in enumerate(zip(saved_leaves, prototype_leaves, strict=True)):
        saved_shape = jnp.shape(leaf)
        if _is_key(fresh) and not _is_key(leaf):
            saved_shape = saved_shape[:-1]  # raw key data has a trailing key-size axis
        if saved_shape != jnp.shape(fresh):
            raise ValueError(
                f"checkpoint: state leaf {index} has shape {saved_shape}, this sampler's has {jnp.shape(fresh)}"
            )
        if _is_key(fresh):
            if not _is_key(leaf):
                # Saved as raw key data (see bicrl.checkpoint): wrap it with the fresh key's implementation.
                leaf = jax.random.wrap_key_data(jnp.asarray(leaf), impl=jax.random.key_impl(fresh))
            restored.append(leaf)
        else:
            # A float where the sampler keeps integers (or the reverse) is not a cast away from right.
            if jnp.result_type(leaf).kind != jnp.result_type(fresh).kind:
                raise ValueError(
                    f"checkpoint: state leaf {index} has dtype {jnp.result_type(leaf)}, "
                    f"this sampler's has {jnp.result_type(fresh)}"
                )
            restored.append(jnp.asarray(leaf, dtype=fresh.dtype))
    return jax.tree.unflatten(tree, restored)


def _is_key(leaf) -> bool:
    return hasattr(leaf, "dtype") and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key)
