"""Reading users' text files with errors that name the file and the line."""

from __future__ import annotations

from pathlib import Path

from bicrl.model.file_limits import MAX_TEXT_BYTES, read_bounded_bytes

__all__ = ["read_utf8_text"]


def read_utf8_text(path, limit: int = MAX_TEXT_BYTES) -> str:
    """The text of ``path`` decoded as UTF-8 (a leading byte-order mark is dropped).

    ``path`` must be a regular file or a pipe, of at most ``limit`` bytes
    (:func:`bicrl.model.file_limits.read_bounded_bytes`): ``--demos /dev/zero`` is refused
    at once instead of filling memory.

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
