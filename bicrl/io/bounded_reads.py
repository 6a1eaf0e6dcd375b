"""Bounded reads of users' files: what kind of file an input may be, how big, and its UTF-8 text.

A crafted or mistaken input must fail with one line, never exhaust memory:

- text inputs (ENV.json, DEMOS.csv, position files, queries.csv) are read from regular
  files or pipes (``--env <(...)``), never from devices (``/dev/zero`` grew to 3 GB in
  2 s) or sockets, and at most :data:`MAX_TEXT_BYTES` of them;
- binary inputs (``.npy`` transitions, checkpoints, posteriors) must be regular files,
  and the sizes their headers declare are checked, before anything is allocated, against
  the bytes the file holds (an uncompressed format) or against this machine's memory
  (a compressed one, netCDF);
- text is decoded as UTF-8 by :func:`read_utf8_text`, whose errors name the file and the line.
"""

from __future__ import annotations

import math
import os
import stat
from pathlib import Path

import numpy as np

__all__ = [
    "MAX_TEXT_BYTES",
    "check_declared_bytes",
    "load_npy",
    "memory_limit",
    "npy_header",
    "open_input",
    "read_bounded_bytes",
    "read_utf8_text",
]

MAX_TEXT_BYTES = 256 * 2**20
"""Largest text input read (256 MiB: about 30 million state-action pairs of DEMOS.csv)."""


def open_input(path, *, allow_pipe: bool):
    """Open ``path`` for reading in binary mode, refusing what is not a regular file (or a pipe).

    The file is checked with ``fstat`` once open, so that a file swapped after a check cannot
    get through; what is not a pipe is opened without blocking (a FIFO without a writer
    would block the open).

    Parameters
    ----------
    path : str or Path
    allow_pipe : bool
        Whether a FIFO (``--env <(...)``) is accepted.

    Returns
    -------
    io.BufferedReader

    Raises
    ------
    ValueError
        ``"<path>: cannot read: ..."`` or ``"<path>: is not a regular file (it is a device)"``.
    """
    path = Path(path)
    try:
        # A pipe is opened blocking, to wait for its writer (non-blocking, a read before it comes finds
        # end-of-file); anything else non-blocking, so that a FIFO swapped in after this check cannot hang us.
        is_pipe = stat.S_ISFIFO(os.stat(path).st_mode)
        flags = os.O_RDONLY if allow_pipe and is_pipe else os.O_RDONLY | getattr(os, "O_NONBLOCK", 0)
        descriptor = os.open(path, flags)
    except OSError as error:
        raise ValueError(f"{path}: cannot read: {error.strerror or error}") from error
    try:
        mode = os.fstat(descriptor).st_mode
        if not (stat.S_ISREG(mode) or (allow_pipe and stat.S_ISFIFO(mode))):
            kinds = "a regular file or a pipe" if allow_pipe else "a regular file"
            raise ValueError(f"{path}: is not {kinds} (it is a {_kind_of_file(mode)})")
        if hasattr(os, "set_blocking"):
            os.set_blocking(descriptor, True)  # a pipe's reads wait for its writer from here on
        return os.fdopen(descriptor, "rb")
    except BaseException:
        os.close(descriptor)
        raise


def _kind_of_file(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "directory"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "device"
    if stat.S_ISFIFO(mode):
        return "pipe"
    return "socket" if stat.S_ISSOCK(mode) else "special file"


def read_bounded_bytes(path, limit: int = MAX_TEXT_BYTES) -> bytes:
    """The bytes of a regular file or pipe ``path``, refused beyond ``limit`` bytes.

    Raises
    ------
    ValueError
        As :func:`open_input`, or ``"<path>: larger than the <limit> bytes bicrl reads ..."``.
    """
    path = Path(path)
    with open_input(path, allow_pipe=True) as handle:
        try:
            # One byte more than the limit tells a file of exactly `limit` bytes from a larger one.
            data = handle.read(limit + 1)
        except OSError as error:
            raise ValueError(f"{path}: cannot read: {error.strerror or error}") from error
    if len(data) > limit:
        raise ValueError(f"{path}: larger than the {limit} bytes ({limit / 2**20:g} MiB) bicrl reads from a text file")
    return data


def memory_limit() -> int | None:
    """Bytes an input's arrays may declare in all: this machine's physical memory (None where unknown)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def check_declared_bytes(source, what: str, n_bytes: int, available: int | None = None) -> None:
    """Refuse an input whose header declares more bytes than it can hold or memory can take.

    Parameters
    ----------
    source : str or Path
        The file, for the message.
    what : str
        What declares the size (``"draws/z/penalty of shape (2, 10)"``).
    n_bytes : int
        The declared size.
    available : int, optional
        The bytes the file holds for this data (uncompressed formats); default: only
        :func:`memory_limit` applies.

    Raises
    ------
    ValueError
        ``"<source>: <what>: <n> bytes declared, but ..."``.
    """
    if available is not None and n_bytes > available:
        raise ValueError(f"{source}: {what}: {n_bytes} bytes declared, but the file holds only {available}")
    limit = memory_limit()
    if limit is not None and n_bytes > limit:
        raise ValueError(
            f"{source}: {what}: {n_bytes / 2**30:.3g} GiB declared, more than this machine's "
            f"{limit / 2**30:.3g} GiB of memory"
        )


def npy_header(handle, source) -> tuple[tuple[int, ...], np.dtype, int]:
    """Read an ``.npy`` header from ``handle`` (at the start of the array) without reading the data.

    Returns
    -------
    shape : tuple of int
    dtype : numpy.dtype
    n_bytes : int
        The bytes the data declares (``prod(shape) * itemsize``).

    Raises
    ------
    ValueError
        ``"<source>: not an .npy array (...)"``, or for object arrays (which would need pickle).
    """
    readers = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
    try:
        version = np.lib.format.read_magic(handle)
        if version not in readers:
            raise ValueError(f"unsupported .npy version {version}")
        shape, _, dtype = readers[version](handle)
    except (ValueError, OSError, EOFError, SyntaxError) as error:
        raise ValueError(f"{source}: not an .npy array ({error})") from error
    if dtype.hasobject:
        raise ValueError(f"{source}: holds Python objects (dtype {dtype}), which bicrl does not read")
    return tuple(shape), dtype, math.prod(shape) * dtype.itemsize


def load_npy(path) -> np.ndarray:
    """Load the ``.npy`` file ``path`` (no pickle) once its header's size is checked against the file's.

    A 72-byte file whose header claims shape (10**6, 4, 10**6) is refused here, where
    ``np.load`` would try to allocate 32 TB.

    Raises
    ------
    ValueError
        Naming the file: not a regular file, not an ``.npy`` array, or a header that
        declares more data than the file holds.
    """
    path = Path(path)
    with open_input(path, allow_pipe=False) as handle:
        shape, dtype, n_bytes = npy_header(handle, path)
        available = os.fstat(handle.fileno()).st_size - handle.tell()
        check_declared_bytes(path, f"array of shape {shape} ({dtype})", n_bytes, available)
        handle.seek(0)
        try:
            return np.load(handle, allow_pickle=False)
        except (ValueError, OSError, EOFError) as error:
            raise ValueError(f"{path}: not a readable .npy array ({error})") from error


def read_utf8_text(path, limit: int = MAX_TEXT_BYTES) -> str:
    """The text of ``path`` decoded as UTF-8 (a leading byte-order mark is dropped).

    ``path`` must be a regular file or a pipe, of at most ``limit`` bytes
    (:func:`read_bounded_bytes`): ``--demos /dev/zero`` is refused at once instead of
    filling memory.

    Raises
    ------
    ValueError
        ``"<path>: cannot read: ..."`` when the file cannot be read, ``"<path>: not a
        regular file or a pipe ..."``, ``"<path>: larger than ..."``, or
        ``"<path>: line <n>: not valid UTF-8 (byte 0x..)"`` naming the first bad line.
    """
    path = Path(path)
    data = read_bounded_bytes(path, limit)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        line = data.count(b"\n", 0, error.start) + 1
        raise ValueError(f"{path}: line {line}: not valid UTF-8 (byte {data[error.start]:#04x})") from error
