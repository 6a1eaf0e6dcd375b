"""One writer per output: an advisory lock beside the file a command writes.

Two ``bicrl infer --out t.nc`` started together would sample side by side, overwrite
each other's checkpoints and both report "Wrote t.nc". The first takes an exclusive,
non-blocking :func:`fcntl.flock` on the hidden lock file ``.t.nc.lock`` beside the
output (its pid written inside, for the message) and holds it until it is done; the
second is refused at once, before it reads anything. The lock is the kernel's: it goes
with the process, so a ``kill -9`` leaves no stale lock (the file may remain, unlocked,
and is reused). It is advisory: it keeps bicrl processes apart, not other programs, and
on network file systems it holds only as far as they implement ``flock``.
"""

from __future__ import annotations

import errno
import os
from contextlib import contextmanager
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no flock; runs are then not kept apart
    fcntl = None

__all__ = ["lock_path", "output_lock"]


def lock_path(output) -> Path:
    """The lock file of ``output``: ``DIR/t.nc`` -> ``DIR/.t.nc.lock``."""
    output = Path(output)
    return output.with_name(f".{output.name}.lock")


def _holder(path: Path) -> str:
    try:
        text = path.read_text(encoding="ascii", errors="replace").strip()
    except OSError:
        return ""
    return f" (pid {text})" if text.isdigit() else ""


@contextmanager
def output_lock(output, option: str = "--out"):
    """Hold the exclusive lock of ``output`` for the duration of the block.

    Raises
    ------
    ValueError
        ``"<option>: <output> is being written by another bicrl process (pid N) ..."``
        when another process holds the lock.
    OSError
        When the lock file cannot be created (naming it).
    """
    path = lock_path(output)
    if fcntl is None:
        yield path
        return
    while True:
        descriptor = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as error:
            os.close(descriptor)
            if error.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            raise ValueError(
                f"{option}: {output} is being written by another bicrl process{_holder(path)}: "
                f"wait for it to finish, or name another output (lock file {path})"
            ) from None
        # The holder before us may have removed the file after we opened it: then we hold the
        # lock of a file no one else can find, and must lock the one that is there now.
        try:
            same = os.path.samestat(os.fstat(descriptor), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(descriptor)
    try:
        os.ftruncate(descriptor, 0)
        os.write(descriptor, f"{os.getpid()}\n".encode("ascii"))
        yield path
    finally:
        # Removed while still locked, so that a waiting process either fails to lock it or finds it gone.
        try:
            path.unlink(missing_ok=True)
        except OSError:
            pass
        os.close(descriptor)
