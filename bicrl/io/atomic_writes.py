"""Writing output files without destroying anything: atomic files, all-or-nothing sets, checks.

- :func:`atomic_write` writes one file through a temporary sibling that then replaces it.
- :func:`atomic_write_all` writes several files all-or-nothing: every file is staged as a
  temporary sibling, and only once all of them are complete are they renamed into place
  (with the old files kept as hard-link backups until the last rename has succeeded).
- :func:`check_outputs` refuses, before any work, an output that is an input (the same
  file, through symlinks and hard links too), a directory, or an existing file that is not
  a regular file (a device such as ``/dev/null``, a FIFO, a socket).

Write errors (a full disk, a netCDF library error) name the output file, never the hidden
temporary: they are raised as :class:`OSError` whose ``filename`` is the output.
"""

from __future__ import annotations

import errno
import os
import re
import secrets
import shutil
import signal
import stat
import tempfile
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NamedTuple

__all__ = [
    "NamedPath",
    "WriteError",
    "atomic_write",
    "atomic_write_all",
    "check_outputs",
    "remove_stale_temporaries",
    "text_writer",
]

WriteFunction = Callable[[Path], Any]


class NamedPath(NamedTuple):
    """A file a command reads or writes, and the option that names it (for error messages).

    Attributes
    ----------
    option : str
        The option it comes from (``"--out"``, ``"--demos"``).
    path : Path
    what : str
        What the file is, when it is not the option's own value (``"the CSV written
        beside table.md"``); empty otherwise.
    """

    option: str
    path: Path
    what: str = ""

    def describe(self) -> str:
        return f"{self.path} ({self.what})" if self.what else str(self.path)


class WriteError(OSError):
    """Writing an output failed for a reason other than an OS error (a library error, say).

    Its message names the output file; the original exception is its ``__cause__``.
    """


# --------------------------------------------------------------------------- checks before any work


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist: nothing to destroy
        return False


def _refusal_of_existing(path: Path) -> str | None:
    """Why ``path`` must not be replaced by a regular file, or None (it is one, or absent)."""
    try:
        mode = os.stat(path).st_mode  # follows symlinks: a link to /dev/null is refused as well
    except FileNotFoundError:
        return None
    except OSError:
        return None  # unreadable metadata: let the write itself report it
    if stat.S_ISDIR(mode):
        return "is a directory, not a file"
    if not stat.S_ISREG(mode):
        return "exists and is not a regular file (a device, FIFO or socket); bicrl replaces only regular files"
    return None


def check_outputs(outputs: Sequence[NamedPath], inputs: Sequence[NamedPath] = ()) -> None:
    """Refuse outputs that would destroy something, before any work is done.

    Parameters
    ----------
    outputs : sequence of NamedPath
        Every file the command will write, derived ones (a CSV beside a table, a
        checkpoint beside a posterior) included.
    inputs : sequence of NamedPath
        Every file the command reads.

    Raises
    ------
    ValueError
        ``"<option>: <path> <what is wrong>"`` if an output is the same file as an input
        (:func:`os.path.samefile`: through symlinks and hard links too), is a directory,
        or exists and is not a regular file.
    """
    for output in outputs:
        reason = _refusal_of_existing(Path(output.path))
        if reason is not None:
            raise ValueError(f"{output.option}: {output.describe()} {reason}")
        for source in inputs:
            if _same_file(Path(output.path), Path(source.path)):
                raise ValueError(
                    f"{output.option}: {output.describe()} is the same file as the input {source.option} "
                    f"{source.describe()}: writing it would destroy that input (name another output)"
                )


# --------------------------------------------------------------------------- staging and committing


def _default_file_mode() -> int:
    # There is no os.getumask before Python 3.13: set and restore it to read it.
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


def _named(error: OSError, path: Path) -> OSError:
    """The same OS error, about ``path`` instead of whatever file it named (a hidden temporary)."""
    if error.errno is None:
        return WriteError(f"{path}: cannot write it: {error}")
    return OSError(error.errno, error.strerror or os.strerror(error.errno), str(path))


def _refuse_to_replace(path: Path) -> None:
    reason = _refusal_of_existing(path)
    if reason is not None:
        code = errno.EISDIR if reason.startswith("is a directory") else errno.EEXIST
        raise OSError(code, reason, str(path))


def _temporary_affixes(path: Path) -> tuple[str, str]:
    """Prefix and suffix of ``path``'s temporaries: ``t.nc`` -> ``.t.``, ``.tmp.nc`` (the suffix kept for writers)."""
    return f".{path.stem}.", f".tmp{path.suffix}"


# mkstemp's random part: 8 characters of this alphabet (CPython's tempfile._RandomNameSequence).
_RANDOM_PART = "[a-z0-9_]{8}"


def remove_stale_temporaries(path) -> list[Path]:
    """Delete temporaries of ``path`` that a killed run left behind (``kill -9`` during a write).

    Only regular files named exactly as :func:`atomic_write` names ``path``'s own
    temporaries (``.t.XXXXXXXX.tmp.nc`` for ``t.nc``) are removed, never another file's.
    Call it while holding the output's lock (:mod:`bicrl.io.output_lock`): a running
    writer's temporary is not stale. Hidden ``.old`` backups are left alone: after a
    crash during the renames one may be the only copy of an old file.

    Returns
    -------
    list of Path
        The files removed.
    """
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    prefix, suffix = _temporary_affixes(path)
    pattern = re.compile(re.escape(prefix) + _RANDOM_PART + re.escape(suffix))
    removed = []
    try:
        names = os.listdir(directory)
    except OSError:
        return removed
    for name in names:
        candidate = directory / name
        if pattern.fullmatch(name) and candidate.is_file() and not candidate.is_symlink():
            try:
                candidate.unlink()
            except OSError:
                continue
            removed.append(candidate)
    return removed


def _stage(path: Path, write_fn: WriteFunction) -> Path:
    """Write ``path``'s new content to a temporary sibling (synced, with the final mode); return it."""
    directory = path.parent if str(path.parent) else Path(".")
    prefix, suffix = _temporary_affixes(path)
    try:
        descriptor, temporary_name = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=directory)
    except OSError as error:
        raise _named(error, path) from error
    os.close(descriptor)
    temporary = Path(temporary_name)
    try:
        try:
            write_fn(temporary)
            if not temporary.is_file():
                raise WriteError(f"{path}: the writer left no file behind")
            with open(temporary, "rb+") as handle:
                os.fsync(handle.fileno())
            # mkstemp makes the file private (0600): give it the mode a plain open() would.
            mode = path.stat().st_mode & 0o777 if path.is_file() else _default_file_mode()
            os.chmod(temporary, mode)
        except WriteError:
            raise
        except OSError as error:
            raise _named(error, path) from error
        except Exception as error:  # a library's own error (netCDF's RuntimeError, ...): name the file
            raise WriteError(f"{path}: cannot write it: {type(error).__name__}: {error}") from error
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    return temporary


@contextmanager
def _interrupts_deferred():
    """Hold back Ctrl-C (SIGINT) and SIGTERM while the staged files are renamed, so that they cannot split them.

    A blocked signal is delivered, and raises KeyboardInterrupt (or :class:`bicrl.cli.termination.Terminated`),
    once the block ends.
    """
    can_block = hasattr(signal, "pthread_sigmask")
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM}) if can_block else None
    try:
        yield
    finally:
        if can_block:
            signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _backup(path: Path) -> Path | None:
    """A hidden second name of ``path``'s current file (a hard link, or a copy), or None if it has none."""
    if not path.is_file():
        return None
    for _ in range(100):
        backup = path.with_name(f".{path.name}.{secrets.token_hex(4)}.old")
        try:
            os.link(path, backup)
        except FileExistsError:
            continue
        except OSError:  # a file system without hard links
            shutil.copy2(path, backup)
        return backup
    raise OSError(errno.EEXIST, "cannot find a free name for a backup", str(path))


def _sync_directory(directory: Path) -> None:
    try:
        descriptor = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(descriptor)
    except OSError:
        pass  # some file systems cannot sync a directory; the renames still happened
    finally:
        os.close(descriptor)


def _commit(staged: list[tuple[Path, Path]]) -> None:
    """Rename every staged temporary onto its path; on any failure put every old file back."""
    backups: list[Path | None] = []
    stranded: list[Path] = []  # backups that could not be put back: the only copies of old files, kept
    done = 0
    try:
        for _, path in staged:
            # One rename is atomic by itself: backups only for sets.
            backups.append(_backup(path) if len(staged) > 1 else None)
        for temporary, path in staged:
            _refuse_to_replace(path)  # it may have become a folder or a FIFO since the check
            try:
                os.replace(temporary, path)
            except OSError as error:
                raise _named(error, path) from error
            done += 1
    except BaseException:
        for (_, path), backup in zip(staged[:done], backups[:done], strict=True):
            try:
                if backup is not None:
                    os.replace(backup, path)
                else:
                    path.unlink(missing_ok=True)  # it did not exist before: all or nothing
            except OSError:
                if backup is not None:
                    stranded.append(backup)
        raise
    finally:
        for backup in backups:
            if backup is not None and backup not in stranded:
                backup.unlink(missing_ok=True)
    for directory in dict.fromkeys(path.parent for _, path in staged):
        _sync_directory(directory if str(directory) else Path("."))


def atomic_write_all(files: Sequence[tuple[Any, WriteFunction]]) -> list[Path]:
    """Write several files all-or-nothing.

    Each ``write_fn(temporary)`` writes its complete file at a temporary sibling of its
    path (same folder, same suffix, so that writers which infer the format from the name
    do the right thing). Only once every file is written and synced are they renamed into
    place, with Ctrl-C held back during the renames. If any writer or rename fails (or
    Ctrl-C arrives while writing), the staged files are removed, every file already renamed
    is put back as it was (or removed, if it did not exist), and the exception propagates:
    the old outputs are untouched. Only a crash of the machine or a ``kill -9`` during the
    renames themselves (microseconds) can leave some files new and others old.

    Parameters
    ----------
    files : sequence of (path, write_fn)
        The outputs (str or Path; folders must exist) and their writers;
        ``write_fn(temporary_path)`` gets a :class:`~pathlib.Path` that exists, empty.

    Returns
    -------
    list of Path
        The paths, in order.

    Raises
    ------
    ValueError
        If two entries name the same file.
    OSError
        Naming the output (never the temporary), if one is a directory or exists and is
        not a regular file, if a folder is missing or not writable, or if a write or
        rename fails; :class:`WriteError` (an OSError) for any other error of a writer,
        chained to it.
    """
    items = [(Path(path), write_fn) for path, write_fn in files]
    resolved = [os.path.realpath(path) for path, _ in items]
    if len(set(resolved)) != len(resolved):
        raise ValueError(f"files name the same output twice: {', '.join(str(path) for path, _ in items)}")
    for path, _ in items:
        _refuse_to_replace(path)
    staged: list[tuple[Path, Path]] = []
    try:
        for path, write_fn in items:
            staged.append((_stage(path, write_fn), path))
        with _interrupts_deferred():
            _commit(staged)
    except BaseException:
        for temporary, _ in staged:
            temporary.unlink(missing_ok=True)
        raise
    return [path for path, _ in items]


def atomic_write(path, write_fn: WriteFunction) -> Path:
    """Write ``path`` atomically: ``write_fn`` writes a temporary file that then replaces it.

    The temporary file lies in the same directory as ``path`` (so that :func:`os.replace`
    is atomic) and ends with the same suffix (so that writers that infer the format from
    the name, such as netCDF engines and ``Figure.savefig``, do the right thing). If
    ``write_fn`` raises (or is interrupted), the temporary file is removed, the exception
    propagates and a pre-existing ``path`` is untouched. One file of
    :func:`atomic_write_all`.

    Parameters
    ----------
    path : str or Path
        The output file. Its directory must exist; if it exists, it must be a regular file.
    write_fn : callable
        ``write_fn(temporary_path)`` writes the complete file at ``temporary_path`` (a
        :class:`~pathlib.Path`, which exists, empty, when it is called).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OSError
        Naming ``path``: if it is a directory or exists and is not a regular file (a
        device, FIFO or socket, which a rename would replace), if its directory does not
        exist or cannot be written, if the write or the replace fails;
        :class:`WriteError` for any other error of ``write_fn``, chained to it.
    """
    return atomic_write_all([(path, write_fn)])[0]


def text_writer(text: str) -> WriteFunction:
    """The write function of a UTF-8 text file holding ``text`` (newlines as given)."""

    def write(temporary: Path) -> None:
        temporary.write_text(text, encoding="utf-8", newline="")

    return write
