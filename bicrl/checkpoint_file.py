"""The checkpoint file: one ``.npz`` of a chunked run's draws so far and its complete sampler state, written and read.

A checkpoint is one ``.npz`` file (numpy's zip of arrays, no pickle), written
atomically with :func:`bicrl.io.atomic_write`, so that a run killed at any moment
leaves either the previous checkpoint or the new one, never half of one. It holds

- ``identity``: a JSON object that says which run this is (sampler and its settings,
  seed, steps, chains, priors, digests of the input files); a resume refuses a
  checkpoint whose identity differs from the command's;
- the position in the run (steps done, total steps, first kept step);
- every leaf of the kernel state (PRNG keys as their raw key data, and the warm-start
  value function among them), in the order of ``jax.tree.flatten``;
- the draws collected so far, one array per field (``draws/z/penalty``, ...);
- ``state_paths``: each state leaf's place in the state (``.z['constraints']``), so that
  the sampled sites in the state can be checked before anything is compiled.

The identity also records ``payload_sha256``, a SHA-256 of every other array (names,
dtypes, shapes and bytes): a resume refuses a file changed after it was written. That
catches edits and corruption, not forgery (anyone can recompute a digest), so every
value read is validated as well: :func:`read_checkpoint` refuses files that are not
regular, duplicate or unknown members, clashing names, headers declaring more data than
the file holds, and :mod:`bicrl.checkpoint_checks` checks the position, the draws and the
state against the run about to resume.

Loading needs no code object: the state's structure comes from a fresh ``init`` of the
same kernel (see :meth:`bicrl.samplers.chunked.ChunkedMCMC.resume_from`), against which
:func:`bicrl.samplers.restore.restored_state` checks every leaf.
"""

from __future__ import annotations

import hashlib
import json
import re
import zipfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bicrl.io import atomic_write
from bicrl.io.bounded_reads import check_declared_bytes, npy_header, open_input
from bicrl.samplers.chunk_progress import ChunkProgress

__all__ = [
    "Checkpoint",
    "payload_digest",
    "read_checkpoint",
    "write_checkpoint",
]

_FORMAT = "bicrl-checkpoint-2"
_DIGEST_KEY = "payload_sha256"
# Every member a checkpoint may hold (numpy's savez adds ".npy" to each name).
_MEMBER = re.compile(
    r"(format|identity|position|state_paths|state/[0-9]{1,6}|state_key/[0-9]{1,6}|draws(/[A-Za-z0-9_.]+)+)"
)


def _flatten_draws(draws: dict, prefix: str = "draws") -> dict:
    arrays = {}
    for name, value in draws.items():
        if "/" in name:
            raise ValueError(f"checkpoint: field name {name!r} contains '/'")
        if isinstance(value, dict):
            arrays.update(_flatten_draws(value, f"{prefix}/{name}"))
        else:
            arrays[f"{prefix}/{name}"] = np.asarray(value)
    return arrays


def payload_digest(arrays: dict) -> str:
    """SHA-256 (hex) of a checkpoint's arrays other than ``identity``: names, dtypes, shapes and bytes."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        if name == "identity":
            continue
        value = np.ascontiguousarray(arrays[name])
        digest.update(json.dumps([name, value.dtype.str, list(value.shape)]).encode())
        digest.update(value.tobytes())
    return digest.hexdigest()


def write_checkpoint(path, progress: ChunkProgress, identity: dict) -> Path:
    """Write ``progress`` and the run's ``identity`` to ``path`` atomically.

    Parameters
    ----------
    path : str or Path
    progress : ChunkProgress
        As handed to :attr:`ChunkedMCMC.chunk_callback`.
    identity : dict
        JSON-serialisable description of the run.

    Returns
    -------
    Path
    """
    # JAX only here, where a sampler's state is written: reading and naming checkpoints needs none,
    # so that a command can check its files before JAX is imported.
    import jax

    from bicrl.samplers.restore import is_key

    if _DIGEST_KEY in identity:
        raise ValueError(f"checkpoint: the identity must not hold {_DIGEST_KEY!r} (the file's own digest)")
    leaves_with_paths = jax.tree_util.tree_flatten_with_path(progress.state)[0]
    arrays = {
        "format": np.asarray(_FORMAT),
        "position": np.asarray([progress.steps_done, progress.total_steps, progress.first_kept_step], np.int64),
        "state_paths": np.asarray(json.dumps([jax.tree_util.keystr(place) for place, _ in leaves_with_paths])),
    }
    for index, (_, leaf) in enumerate(leaves_with_paths):
        if is_key(leaf):
            arrays[f"state_key/{index}"] = np.asarray(jax.random.key_data(leaf))
        else:
            arrays[f"state/{index}"] = np.asarray(leaf)
    arrays.update(_flatten_draws(progress.draws))
    recorded = {**identity, _DIGEST_KEY: payload_digest(arrays)}
    arrays["identity"] = np.asarray(json.dumps(recorded, sort_keys=True))

    def write(temporary: Path):
        with open(temporary, "wb") as handle:
            np.savez(handle, **arrays)

    return atomic_write(path, write)


class Checkpoint(NamedTuple):
    """What :func:`read_checkpoint` returns.

    Attributes
    ----------
    identity : dict
        The run's identity (without the payload digest, which has been checked).
    progress : ChunkProgress
        ``state`` is the list of leaves (raw key data where the state holds a PRNG key),
        for :meth:`~bicrl.samplers.chunked.ChunkedMCMC.resume_from`.
    state_paths : list of str
        Each leaf's place in the state, as :func:`jax.tree_util.keystr` writes it.
    """

    identity: dict
    progress: ChunkProgress
    state_paths: list


def _reject_duplicate_keys(pairs):
    keys = [key for key, _ in pairs]
    if len(set(keys)) != len(keys):
        duplicated = sorted({key for key in keys if keys.count(key) > 1})
        raise ValueError(f"key {duplicated[0]!r} appears twice")
    return dict(pairs)


def _read_members(path: Path) -> dict:
    """The arrays of the zip file ``path``, each header checked against its member's size before loading."""
    arrays = {}
    with open_input(path, allow_pipe=False) as handle, zipfile.ZipFile(handle) as archive:
        members = archive.infolist()
        names = [member.filename for member in members]
        if len(set(names)) != len(names):
            duplicated = sorted({name for name in names if names.count(name) > 1})
            raise ValueError(f"{path}: damaged bicrl checkpoint (member {duplicated[0]!r} appears twice)")
        declared = 0
        for member in members:
            name = member.filename.removesuffix(".npy")
            if not member.filename.endswith(".npy") or not _MEMBER.fullmatch(name):
                raise ValueError(f"{path}: not a bicrl checkpoint (unexpected member {member.filename!r:.80})")
            with archive.open(member) as stream:
                shape, dtype, n_bytes = npy_header(stream, f"{path}: {name}")
                declared += n_bytes
                check_declared_bytes(path, f"{name} of shape {shape}", n_bytes, member.file_size - stream.tell())
                check_declared_bytes(path, "the arrays together", declared)
                stream.seek(0)
                arrays[name] = np.lib.format.read_array(stream, allow_pickle=False)
    return arrays


def _string(arrays: dict, name: str, path: Path) -> str:
    value = arrays.get(name)
    if value is None:
        raise ValueError(f"{path}: {name}: missing (damaged bicrl checkpoint)")
    if value.shape != () or value.dtype.kind != "U":
        raise ValueError(f"{path}: {name}: must be one string, got {value.dtype} of shape {value.shape}")
    return str(value)


def _json(arrays: dict, name: str, path: Path, kind: type):
    try:
        value = json.loads(_string(arrays, name, path), object_pairs_hook=_reject_duplicate_keys)
    except (ValueError, RecursionError) as error:  # JSONDecodeError is a ValueError
        raise ValueError(f"{path}: {name}: not valid JSON ({error})") from error
    if not isinstance(value, kind):
        raise ValueError(f"{path}: {name}: must be a JSON {kind.__name__}, got {type(value).__name__}")
    return value


def _position(arrays: dict, path: Path) -> tuple[int, int, int]:
    position = arrays.get("position")
    if position is None or position.shape != (3,) or not np.issubdtype(position.dtype, np.integer):
        got = "nothing" if position is None else f"{position.dtype} of shape {position.shape}"
        raise ValueError(f"{path}: position: must be 3 integers (steps done, total, first kept), got {got}")
    steps_done, total_steps, first_kept_step = (int(value) for value in position)
    return steps_done, total_steps, first_kept_step


def _state_leaves(arrays: dict, path: Path) -> list:
    leaves = {}
    for name, value in arrays.items():
        kind, _, index = name.partition("/")
        if kind in ("state", "state_key"):
            if int(index) in leaves:
                raise ValueError(f"{path}: {name}: clashes with another state leaf of index {index}")
            if kind == "state_key" and value.dtype != np.uint32:
                raise ValueError(f"{path}: {name}: PRNG key data must be uint32, got {value.dtype}")
            leaves[int(index)] = value
    if sorted(leaves) != list(range(len(leaves))):
        raise ValueError(f"{path}: state: leaves missing (damaged bicrl checkpoint)")
    return [leaves[index] for index in range(len(leaves))]


def _draws(arrays: dict, path: Path) -> dict:
    draws: dict = {}
    for name in sorted(name for name in arrays if name.startswith("draws/")):
        parts = name.split("/")[1:]
        node = draws
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"{path}: {name}: clashes with the array {'/'.join(['draws', *parts[:-1]])}")
        if parts[-1] in node:
            raise ValueError(f"{path}: {name}: clashes with the fields under it")
        value = arrays[name]
        if not (np.issubdtype(value.dtype, np.number) or value.dtype == np.bool_):
            raise ValueError(f"{path}: {name}: dtype {value.dtype}, expected numbers")
        node[parts[-1]] = value
    return draws


def read_checkpoint(path) -> Checkpoint:
    """Read a checkpoint written by :func:`write_checkpoint`; its structure is checked, not yet its values.

    Returns
    -------
    Checkpoint
        ``(identity, progress, state_paths)``; check the values against the run with
        :func:`bicrl.checkpoint_checks.validate_checkpoint`.

    Raises
    ------
    ValueError
        Naming the file (and the field), when it is not a regular file, not a complete
        bicrl checkpoint, holds duplicate, unknown or clashing members, declares more data
        than it holds, or its arrays do not match the digest recorded in its identity.
    """
    path = Path(path)
    try:
        arrays = _read_members(path)
    except (OSError, zipfile.BadZipFile, EOFError, zipfile.LargeZipFile) as error:
        raise ValueError(f"{path}: not a readable bicrl checkpoint ({error})") from error
    except ValueError as error:
        if str(error).startswith(str(path)):
            raise
        raise ValueError(f"{path}: not a readable bicrl checkpoint ({error})") from error
    if "format" not in arrays or arrays["format"].shape != () or str(arrays["format"]) != _FORMAT:
        raise ValueError(f"{path}: not a bicrl checkpoint (format {_FORMAT!r} expected)")
    identity = _json(arrays, "identity", path, dict)
    recorded = identity.pop(_DIGEST_KEY, None)
    if recorded != payload_digest(arrays):
        raise ValueError(
            f"{path}: {_DIGEST_KEY}: the arrays do not match the digest in the identity "
            "(the file was changed after it was written)"
        )
    steps_done, total_steps, first_kept_step = _position(arrays, path)
    state = _state_leaves(arrays, path)
    state_paths = _json(arrays, "state_paths", path, list)
    if len(state_paths) != len(state) or not all(isinstance(place, str) for place in state_paths):
        raise ValueError(f"{path}: state_paths: must name each of the {len(state)} state leaves")
    draws = _draws(arrays, path)
    return Checkpoint(identity, ChunkProgress(steps_done, total_steps, first_kept_step, state, draws), state_paths)
