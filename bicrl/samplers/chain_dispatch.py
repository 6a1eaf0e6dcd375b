"""How :class:`~bicrl.samplers.chunked.ChunkedMCMC` runs a chunk over its chains, and stores their draws.

- :func:`chunk_over_chains`: the jitted chunk of every chain, for a ``chain_method``;
- :class:`ChainDispatch`: ``"parallel"`` on CPU, one asynchronous call of the one-chain
  chunk per chain, each on a device of its own in turn (the devices are the host's cores);
- :class:`StatePacking`: a chain's state as one flat buffer per dtype between those calls;
- :func:`chain_first`: a chunk's draws fetched to the host, chain axis first;
- :func:`concatenate_blocks`, :func:`draws_on_device` and :func:`aligned_empty`: the
  chunks' host draws joined in arrays aligned as XLA's CPU buffers are, so that the device
  arrays made from them share their memory.

The measurements behind these choices are in ``benchmarks/README.md`` (benchmark 2 and
the text above its table).
"""

from __future__ import annotations

import concurrent.futures
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from bicrl.samplers.restore import is_key

__all__ = [
    "ChainDispatch",
    "StatePacking",
    "aligned_empty",
    "chain_devices",
    "chain_first",
    "chunk_over_chains",
    "concatenate_blocks",
    "device_groups",
    "draws_on_device",
    "map_over_chains",
]


def device_groups(num_chains: int) -> int:
    """Devices to spread ``num_chains`` chains over: the largest divisor of it with a device each."""
    devices = min(jax.local_device_count(), num_chains)
    return max(count for count in range(1, devices + 1) if num_chains % count == 0)


def chain_devices(num_chains: int) -> list:
    """The device of each chain when chains are dispatched one by one: the local devices in turn."""
    devices = jax.local_devices()
    return [devices[chain % len(devices)] for chain in range(num_chains)]


def map_over_chains(function, num_chains: int, chain_method):
    """One chain's ``function(state)`` -> the same over a leading chain axis.

    ``"vectorized"`` (and one chain) hands the batch to ``function`` itself (the kernel
    batches its chains); a callable ``chain_method`` maps it; otherwise ``lax.map`` runs
    the chains one after another (``"parallel"`` is :func:`chunk_over_chains`'s).
    """
    if num_chains == 1 or chain_method == "vectorized":
        return function
    if callable(chain_method):
        return chain_method(function)
    return lambda states: lax.map(function, states)


def chunk_over_chains(chunk, num_chains: int, chain_method, per_chain_devices: list | None = None):
    """The chunk of every chain, ready to call as ``function(state, n_steps) -> (state, buffer)``.

    Parameters
    ----------
    chunk : callable
        ``chunk(state, n_steps) -> (state, buffer)`` on the state as the kernel takes it
        (one chain, or the batch of a ``"vectorized"`` kernel); not jitted. ``n_steps`` is
        a traced int32 scalar: one compilation serves every chunk length.
    num_chains : int
    chain_method : str or callable
        As in :class:`~bicrl.samplers.chunked.ChunkedMCMC`.
    per_chain_devices : list, optional
        One device per chain: dispatch every chain as its own call (:class:`ChainDispatch`).

    Returns
    -------
    callable
        A jitted function, or a :class:`ChainDispatch` (whose states are lists, one packed
        state per chain: see :meth:`ChainDispatch.split`).
    """
    if per_chain_devices is not None:
        return ChainDispatch(chunk, per_chain_devices)
    if chain_method == "parallel" and num_chains > 1:
        # The chain axis sharded over a mesh of devices, each vectorising its own chains: the
        # state stays sharded from chunk to chunk (a pmap reshaped every state leaf eagerly
        # around each call).
        groups = device_groups(num_chains)
        mesh = jax.sharding.Mesh(np.asarray(jax.local_devices()[:groups]), ("chains",))
        chains = jax.sharding.PartitionSpec("chains")
        mapped = jax.shard_map(
            lambda states, n_steps: jax.vmap(lambda s: chunk(s, n_steps))(states),
            mesh=mesh,
            in_specs=(chains, jax.sharding.PartitionSpec()),
            out_specs=chains,
            check_vma=False,
        )
        return jax.jit(mapped)
    # n_steps is a tracer closed over by the mapped function: unbatched, one trip count.
    return jax.jit(lambda state, n_steps: map_over_chains(lambda s: chunk(s, n_steps), num_chains, chain_method)(state))


class ChainDispatch:
    """The one-chain chunk called once per chain, each chain on its own device (CPU ``"parallel"``).

    On CPU, one ``shard_map`` program over the cores runs its partitions slower than
    separate executables do side by side (they contend inside XLA's CPU runtime), so every
    chain is its own asynchronous call: the chains of a chunk run side by side, each device
    taking its chains in turn. The first chunk compiles one executable per device in
    threads (XLA compiles without the interpreter lock); the one trace, which runs
    NumPyro's global effect handlers, is made before them on the calling thread, and the
    threads reuse it. Between chunks a chain's state travels packed (:class:`StatePacking`),
    because each ``jax.device_put`` and each argument of a call has a fixed cost.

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
            self._packing = packing = StatePacking.of(jax.tree.map(lambda leaf: leaf[0], state), len(self.devices))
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


class StatePacking(NamedTuple):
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
    def of(cls, chain_state, n_chains: int) -> StatePacking:
        """The packing of states shaped like ``chain_state`` (one chain's), for ``n_chains`` chains."""
        leaves, tree = jax.tree.flatten(chain_state)
        key_impls = [jax.random.key_impl(leaf) if is_key(leaf) else None for leaf in leaves]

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


def chain_first(buffer, collect_fields: tuple, num_chains: int, chain_method) -> dict:
    """A chunk's collected fields fetched to the host -> field -> block with a leading chain axis.

    Parameters
    ----------
    buffer : tuple or list of tuple
        One array pytree per field, of shape ``(steps, ...)`` for one chain, ``(steps,
        chains, ...)`` from a ``"vectorized"`` kernel, ``(chains, steps, ...)`` from a
        mapped chunk; or a list of one-chain buffers from :class:`ChainDispatch`.
    collect_fields : tuple of str
    num_chains : int
    chain_method : str or callable

    Returns
    -------
    dict
        Field -> pytree of arrays of shape ``(num_chains, steps, ...)``.
    """
    if isinstance(buffer, list):
        # One buffer per chain (ChainDispatch): stacked here, on the host.
        blocks = [dict(zip(collect_fields, chain_buffer, strict=True)) for chain_buffer in buffer]
        return jax.tree.map(lambda *chains: np.stack(chains), *blocks)
    block = dict(zip(collect_fields, buffer, strict=True))
    if num_chains == 1:
        return jax.tree.map(lambda leaf: leaf[None], block)
    if chain_method == "vectorized":
        return jax.tree.map(lambda leaf: np.swapaxes(leaf, 0, 1), block)
    # Mapped chunks already have the chain axis first; the buffer's step axis is second.
    return block


def draws_on_device(blocks: list, collect_fields: tuple) -> tuple[dict, dict]:
    """A run's host blocks -> its draws on the device, by chain and flat; ``blocks`` is emptied.

    Parameters
    ----------
    blocks : list of dict
        As for :func:`concatenate_blocks`; cleared once joined.
    collect_fields : tuple of str

    Returns
    -------
    (dict, dict)
        Field -> arrays of shape ``(num_chains, draws, ...)``, and the same of shape
        ``(num_chains * draws, ...)`` (NumPyro's ``get_samples`` default), sharing one
        memory; field -> None for both when there are no draws.
    """
    merged = concatenate_blocks(blocks, collect_fields)
    # The blocks go before the device arrays are made, so that a run's draws are held at
    # most twice, never three times (on large grids they are most of the memory).
    blocks.clear()
    # may_alias: the merged host arrays are this run's own and aligned as XLA's CPU buffers
    # are, so the device arrays share their memory instead of copying it. The chains merged
    # into one axis are views of the same memory, made here for the same reason (a reshape
    # on the device copies). The merged size is written out: -1 is ambiguous for a zero-sized site.
    flat = {
        name: jax.tree.map(lambda leaf: leaf.reshape((leaf.shape[0] * leaf.shape[1],) + leaf.shape[2:]), value)
        for name, value in merged.items()
    }
    merged, flat = jax.device_put((merged, flat), may_alias=True)
    if not merged:
        merged = flat = {name: None for name in collect_fields}
    return merged, flat


def concatenate_blocks(blocks: list, collect_fields: tuple) -> dict:
    """Field -> the blocks' draws concatenated along the step axis (axis 1), in fresh aligned arrays.

    Parameters
    ----------
    blocks : list of dict
        Field -> pytree of host arrays of shape ``(num_chains, steps, ...)``, one dict a chunk.
    collect_fields : tuple of str
    """
    if not blocks:
        return {}

    def concatenate(*parts):
        shape = list(parts[0].shape)
        shape[1] = sum(part.shape[1] for part in parts)
        return np.concatenate(parts, axis=1, out=aligned_empty(tuple(shape), parts[0].dtype))

    return {name: jax.tree.map(concatenate, *[block[name] for block in blocks]) for name in collect_fields}


def aligned_empty(shape: tuple, dtype, alignment: int = 64) -> np.ndarray:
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
