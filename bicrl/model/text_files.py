"""Reading users' text files with errors that name the file and the line."""

from __future__ import annotations

from pathlib import Path

__all__ = ["read_utf8_text"]


def read_utf8_text(path) -> str:
    """The text of ``path`` decoded as UTF-8 (a leading byte-order mark is dropped).

    Raises
    ------
    ValueError
        ``"<path>: cannot read: ..."`` when the file cannot be read, or
        ``"<path>: line <n>: not valid UTF-8 (byte 0x..)"`` naming the first bad line.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise ValueError(f"{path}: cannot read: {error.strerror or error}") from error
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        line = data.count(b"\n", 0, error.start) + 1
        raise ValueError(f"{path}: line {line}: not valid UTF-8 (byte {data[error.start]:#04x})") from error
